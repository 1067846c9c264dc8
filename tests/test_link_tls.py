"""TLS endpoints with mutual authentication over real Zenoh (certificates made with openssl)."""
import asyncio
import json
import time

import pytest

from mission.link.messages import Pose
from mission.link.session import Link
from mission.link.settings import LinkSettings, TlsSettings
from planner.validate import Section
from mission.ports import free_ports
from tests.fixtures.zenoh import make_tls_certs

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("no_thread_leak")]


async def test_mutual_tls_links_peers_of_one_ca_only(tmp_path, link_net):
    good = make_tls_certs(tmp_path / "pki", names=("r1", "r2"), ca="ca")
    rogue = make_tls_certs(tmp_path / "rogue", names=("intruder",), ca="other-ca")
    p1, p2, p3 = free_ports(3)

    def settings(cert, key, ca, listen, connect):
        return LinkSettings(prefix="tls", listen=(listen,), connect=connect, key_file=link_net.key_file,
                            tls=TlsSettings(ca, cert, key), open_delay_ms=100)

    s1 = settings(good["r1"], good["r1-key"], good["ca"], f"tls/127.0.0.1:{p1}", ())
    s2 = settings(good["r2"], good["r2-key"], good["ca"], f"tls/127.0.0.1:{p2}", (f"tls/127.0.0.1:{p1}",))
    # the intruder trusts our CA but its own certificate is signed by another one
    s3 = settings(rogue["intruder"], rogue["intruder-key"], good["ca"], f"tls/127.0.0.1:{p3}",
                  (f"tls/127.0.0.1:{p1}",))
    async with Link(s1, "robot1") as r1, Link(s2, "robot2") as r2:
        sub = r2.poses(1)
        deadline = time.monotonic() + 3
        while "robot1" not in r2.alive and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        assert "robot1" in r2.alive
        await asyncio.sleep(0.05)
        r1.publish_pose(Pose(robot=1, t=1.0, position=[1, 2, 3], velocity=[0, 0, 0], yaw=0.0))
        while sub.latest is None and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        assert sub.latest.position == (1.0, 2.0, 3.0)
        assert all(link.src.startswith("tls/") for link in r2.session.info.links())
        async with Link(s3, "ground") as intruder:
            await asyncio.sleep(1.0)   # several connect retries
            assert "ground" not in r1.alive and not intruder.alive


def test_tls_section_parsing(tmp_path):
    pki = make_tls_certs(tmp_path, names=("g",))
    cfg = tmp_path / "g.yaml"
    cfg.write_text(json.dumps({"link": {"listen": ["tls/0.0.0.0:7447"], "key_file": "k.key",
                                        "tls": {"root_ca": "ca.pem", "cert": "g.pem", "key": "g-key.pem"}}}))
    s = LinkSettings.from_section(Section.from_yaml(cfg).section("link"))
    assert s.tls == TlsSettings(pki["ca"], pki["g"], pki["g-key"])
    zc = s.to_zenoh_config()
    assert json.loads(zc.get_json("transport/link/tls/root_ca_certificate")) == str(pki["ca"])
    assert json.loads(zc.get_json("transport/link/tls/enable_mtls")) is True
    cfg.write_text(json.dumps({"link": {"listen": ["tls/0.0.0.0:7447"], "key_file": "k.key",
                                        "tls": {"root_ca": "ca.pem", "cert": "g.pem"}}}))
    from planner.validate import InputError

    with pytest.raises(InputError, match="link.tls.key: cert and key go together"):
        LinkSettings.from_section(Section.from_yaml(cfg).section("link"))
