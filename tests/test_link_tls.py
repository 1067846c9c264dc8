"""TLS endpoints with mutual authentication over real Zenoh (certificates made with openssl, and by
scripts/make-link-certs.sh): the settings, Zenoh's access control per certificate, and the real
runners pushing, starting and flying over mutual TLS while intruders without a valid certificate
are refused in the handshake."""
import asyncio
import contextlib
import json
import time

import pytest

from mission.link.messages import State
from mission.link.session import Link
from mission.link.settings import LinkSettings, TlsSettings
from planner.validate import Section
from mission.ports import free_ports
from tests.fixtures.zenoh import make_tls_certs

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("no_thread_leak")]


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


def _script_certs(directory):
    """The certificates of a pair as the documented script makes them (hosts on loopback)."""
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "scripts" / "make-link-certs.sh"
    subprocess.run([str(script), str(directory), "ground=127.0.0.1", "robot1=127.0.0.1", "robot2=127.0.0.1"],
                   check=True, capture_output=True, timeout=60)
    return directory


async def test_access_control_lets_each_certificate_publish_only_its_own_keys(tmp_path, link_net):
    """Mutual TLS with Zenoh's access control (the field default): a node holding robot 1's
    certificate -- a stolen one, say -- reaches the others, but what it puts on robot 2's keys is
    dropped by Zenoh before the link code sees it; on robot 1's own keys it still meets the HMAC."""
    import zenoh

    pki = _script_certs(tmp_path / "pki")
    pg, p2, pi = free_ports(3)

    def settings(node, listen, connect):
        return LinkSettings(prefix="acl", listen=(listen,), connect=connect, key_file=link_net.key_file,
                            tls=TlsSettings(pki / "ca.pem", pki / f"{node}.pem", pki / f"{node}-key.pem"),
                            open_delay_ms=100)

    async with Link(settings("ground", f"tls/127.0.0.1:{pg}", ()), "ground") as g, \
            Link(settings("robot2", f"tls/127.0.0.1:{p2}", (f"tls/127.0.0.1:{pg}",)), "robot2") as r2:
        deadline = time.monotonic() + 3
        while "robot2" not in g.alive and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        assert "robot2" in g.alive                                  # allowed traffic flows
        own, other = g.states(1), g.states(2)
        await asyncio.sleep(0.3)                                    # the subscriptions reach robot 2
        r2.publish_state(State(robot=2, t=time.time(), state="waiting_plan"))
        intruder_cfg = settings("robot1", f"tls/127.0.0.1:{pi}", (f"tls/127.0.0.1:{pg}",)).to_zenoh_config()
        intruder = zenoh.open(intruder_cfg)                          # raw Zenoh, robot 1's certificate
        try:
            await asyncio.sleep(0.5)
            for _ in range(5):
                intruder.put("acl/robot2/state", b'{"type":"state","v":1,"robot":2,"t":0,"state":"aborted"}')
                intruder.put("acl/robot1/state", b"garbage")
            deadline = time.monotonic() + 3
            while own.rejected < 5 and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
        finally:
            intruder.close()
        assert own.rejected == 5                                    # its own keys: refused by the HMAC
        assert other.rejected == 0 and other.latest.state == "waiting_plan"   # robot 2's: never delivered


def test_the_cert_script_names_each_node_and_keeps_keys_private(tmp_path):
    import stat
    import subprocess

    pki = _script_certs(tmp_path / "pki")
    for node in ("ground", "robot1", "robot2"):
        out = subprocess.run(["openssl", "x509", "-in", str(pki / f"{node}.pem"), "-noout", "-subject", "-ext",
                              "subjectAltName"], capture_output=True, text=True, check=True).stdout
        assert f"CN = {node}" in out and "127.0.0.1" in out
        assert stat.S_IMODE((pki / f"{node}-key.pem").stat().st_mode) == 0o600
        subprocess.run(["openssl", "verify", "-CAfile", str(pki / "ca.pem"), str(pki / f"{node}.pem")],
                       check=True, capture_output=True)


def test_missing_tls_files_are_named_when_the_link_opens(tmp_path, link_net):
    from mission.link.session import LinkError

    s = LinkSettings(prefix="tls", listen=("tls/127.0.0.1:1",), key_file=link_net.key_file,
                     tls=TlsSettings(tmp_path / "ca.pem", tmp_path / "r1.pem", tmp_path / "r1-key.pem"))

    async def open_it():
        async with Link(s, "robot1"):
            pass

    with pytest.raises(LinkError, match=r"link.tls.root_ca: file not found: .*ca.pem.*make-link-certs.sh"):
        asyncio.run(open_it())


def _tls_link(link_net, pki, node: str) -> dict:
    """`node`'s link section on tls/ endpoints with its certificate from `pki` (access control on)."""
    section = link_net.link_section(node)
    for k in ("listen", "connect"):
        section[k] = [e.replace("tcp/", "tls/") for e in section[k]]
    section["tls"] = {"root_ca": str(pki / "ca.pem"), "cert": str(pki / f"{node}.pem"),
                      "key": str(pki / f"{node}-key.pem"), "access_control": True}
    return section


@pytest.mark.timeout(120)
async def test_the_runners_push_start_and_fly_over_mutual_tls_and_refuse_who_has_no_valid_certificate(
        tmp_path, link_net):
    """The field default with the real runners as processes: certificates from
    scripts/make-link-certs.sh, tls/ endpoints, mutual TLS and Zenoh's access control. Push, start and
    the flight go over TLS. Intruders, each its own raw Zenoh session, trying to reach both robots
    during the flight: a certificate of another CA, robot 1's certificate with another private key,
    and no certificate at all are refused in the handshake; robot 2's stolen certificate (with its
    key) connects, but what it puts on robot 1's keys is dropped by the access control and what it
    puts on its own keys meets the HMAC. Both robots keep flying the plan."""
    from mission.cli import EXIT_INTERRUPTED
    from tests.fixtures.attacker import Attacker
    from tests.fixtures.runner_procs import refusal_line, runner_processes

    pki = _script_certs(tmp_path / "pki")
    rogue = make_tls_certs(tmp_path / "rogue", names=("robot1",), ca="rogue-ca")
    links = {r: _tls_link(link_net, pki, f"robot{r}") for r in (1, 2)}
    g = _tls_link(link_net, pki, "ground")
    gsettings = LinkSettings(prefix=g["prefix"], listen=tuple(g["listen"]), connect=tuple(g["connect"]),
                             key_file=link_net.key_file, open_delay_ms=100,
                             tls=TlsSettings(pki / "ca.pem", pki / "ground.pem", pki / "ground-key.pem"))
    robots = [links[1]["listen"][0], links[2]["listen"][0]]
    ca = pki / "ca.pem"
    refused = {"a certificate of another CA": {"root_ca": ca, "cert": rogue["robot1"], "key": rogue["robot1-key"]},
               "robot 1's certificate with another key": {"root_ca": ca, "cert": pki / "robot1.pem",
                                                          "key": rogue["robot1-key"]},
               "no certificate": {"root_ca": ca}}
    forged = b'{"type":"state","v":1,"robot":%d,"t":%.3f,"state":"aborted","reason":"forged"}'
    prefix = link_net.prefix
    async with runner_processes(tmp_path, link_net, links=links, ground_link=gsettings) as duo:
        await duo.executing()
        assert duo.glink.session.info.links() and all(lk.src.startswith("tls/") for lk in duo.glink.session.info.links())
        with contextlib.ExitStack() as stack:
            intruders = {what: stack.enter_context(Attacker(robots, tls=tls)) for what, tls in refused.items()}
            stolen = stack.enter_context(Attacker(robots, tls={"root_ca": ca, "cert": pki / "robot2.pem",
                                                               "key": pki / "robot2-key.pem"}))
            for _ in range(20):
                await asyncio.sleep(0.05)
                for att in (*intruders.values(), stolen):
                    for r in (1, 2):
                        att.put(f"{prefix}/robot{r}/state", forged % (r, time.time()))
            for what, att in intruders.items():
                assert not att.peers(), f"{what}: connected to {att.peers()}"
            assert stolen.peers()                                     # a valid certificate connects
        for r in (1, 2):                                              # still flying the plan, over TLS
            assert duo.state(r) == "executing" and duo.ap(r).mode == "OFFBOARD", (r, duo.reason(r))
    assert duo.exit_codes == {"robot1": EXIT_INTERRUPTED, "robot2": EXIT_INTERRUPTED}
    # robot 1 met the stolen certificate's puts on robot 2's key (refused by the HMAC); robot 2 never
    # saw the puts on robot 1's key (dropped by the access control before the link code)
    line1, line2 = refusal_line(duo.flight_log(1)), refusal_line(duo.flight_log(2))
    assert "unsigned states" in line1, line1
    assert "states" not in line2, line2
