"""Robot 1's litter tracks on the link (mission.link: `LitterTracks`, sealed by mission.link.envelope):
real Zenoh sessions on loopback; the ground receives them and `mission status` shows them; an attacker,
its own raw Zenoh client without the key (tests/fixtures/attacker.py), forges, tampers with and
replays tracks: none is taken, each is counted."""
import asyncio
import json
import time

import pytest

from mission.cli import main
from mission.link import keys
from mission.link.messages import LitterTracks, MessageError
from mission.link.session import Link
from mission.litter_status import litter_lines
from mission.litter_tracker import LitterObservation, LitterTracker
from tests.fixtures.attacker import Attacker
from tests.runner_e2e_rig import wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60), pytest.mark.usefixtures("no_python_thread_leak")]


def tracks_at(t: float, xy=(1.0, 2.0)) -> LitterTracks:
    tracker = LitterTracker([((1.2, 2.1), 0.5)], t0=t - 1.0)
    tracker.update([LitterObservation(t, xy, [[1e-3, 0.0], [0.0, 1e-3]])], t)
    return LitterTracks(t, [tr.to_json() for tr in tracker.tracks], frames=30)


def _forged_sig(payload: bytes) -> bytes:
    """The envelope's header with a wrong MAC: what an attacker who read the code can make."""
    return b"litter-signed/1\n" + b"ab" * 32 + b"\n" + b"%d %.6f\n" % (int(time.time() * 1e6), time.time()) + payload


async def test_the_ground_takes_robot_1s_tracks_and_refuses_forged_tampered_and_replayed_ones(link_net):
    prefix = link_net.prefix
    key = keys.litter_tracks(prefix)
    async with Link(link_net.settings("ground"), "ground") as glink, \
            Link(link_net.settings("robot1"), "robot1") as r1:
        sub = glink.litter_tracks()
        with Attacker([link_net.endpoint("ground"), link_net.endpoint("robot1")]) as att:   # reaches both
            att.record(key)
            await asyncio.sleep(0.5)                                   # the sessions have met
            deadline = time.monotonic() + 5.0                    # until both have heard robot 1
            while not (sub.latest is not None and att.copies(key)) and time.monotonic() < deadline:
                genuine = tracks_at(time.time())
                r1.publish_litter_tracks(genuine)
                await asyncio.sleep(0.1)
            assert att.copies(key), "the attacker never heard robot 1"
            await wait_until(lambda: sub.latest is not None and sub.latest.t == genuine.t, 2.0, "robot 1's tracks")
            assert sub.latest.tracks == genuine.tracks and sub.latest.frames == 30
            # now the attacker: a piece 10 m away, unsigned, with a made-up MAC, the genuine message
            # with its position changed, and the genuine bytes replayed
            fake = tracks_at(time.time(), xy=(11.0, 2.0)).to_bytes()
            captured = att.copies(key)[-1]
            tampered = captured.replace(b'"xy":[1.0', b'"xy":[9.0') if b'"xy":[1.0' in captured else \
                captured[:-20] + b"9" + captured[-19:]
            assert tampered != captured
            for _ in range(5):
                att.put(key, fake)
                att.put(key, _forged_sig(fake))
                att.put(key, tampered)
                att.put(key, captured)
                await asyncio.sleep(0.05)
            await wait_until(lambda: sum(glink.refusals.totals.values()) >= 15, 3.0, "the refusals")
            assert sub.latest.tracks == genuine.tracks                 # nothing forged was taken
            refused = glink.refusals.totals
            assert any("unsigned" in k for k in refused), refused
            assert any("forged" in k for k in refused), refused
            assert any("replayed" in k or "stale" in k for k in refused), refused
            # robot 1 goes on: its next tracks are taken again
            later = tracks_at(time.time(), xy=(1.1, 2.0))
            r1.publish_litter_tracks(later)
            await wait_until(lambda: sub.latest.tracks == later.tracks, 3.0, "robot 1's next tracks")


async def test_mission_status_shows_the_tracks(link_net, tmp_path, capsys):
    config = link_net.write_ground_config(tmp_path / "ground.yaml")
    async with Link(link_net.settings("robot1"), "robot1") as r1:
        stop = asyncio.Event()

        async def send():
            while not stop.is_set():
                r1.publish_litter_tracks(tracks_at(time.time()))
                await asyncio.sleep(0.1)
        task = asyncio.create_task(send())
        try:
            rc = await asyncio.to_thread(main, ["status", "--config", str(config), "--once", "--wait", "2.0"])
        finally:
            stop.set()
            await task
    out = capsys.readouterr().out
    assert rc == 3                                                     # no robot states here: a timeout ...
    assert "litter: 1 tracked (30 frames)" in out                      # ... but the tracks are shown
    (line,) = [ln for ln in out.splitlines() if ln.startswith("litter 1")]
    assert "prior" in line and "x   1.0" in line and "y   2.0" in line and len(line) <= 100


def test_a_malformed_tracks_message_is_refused_naming_the_field():
    good = tracks_at(100.0).to_dict()
    for change, field in ((lambda d: d["tracks"][0].update(xy=[1.0]), "tracks[0].xy"),
                          (lambda d: d["tracks"][0].update(cov=[-1.0] + [0.0] * 9), "tracks[0].cov"),
                          (lambda d: d["tracks"][0].update(evil=1), "tracks[0]"),
                          (lambda d: d.update(tracks=[d["tracks"][0]] * 33), "tracks")):
        d = json.loads(json.dumps(good))
        change(d)
        with pytest.raises(MessageError) as err:
            LitterTracks.from_dict(d)
        assert err.value.field == field
    assert LitterTracks.from_bytes(tracks_at(100.0).to_bytes()).tracks == tracks_at(100.0).tracks


def test_status_lines_fit_and_say_what_is_tracked():
    msg = tracks_at(100.0)
    lines = litter_lines(msg, 0.2, 100.5)
    assert lines[0] == "litter: 1 tracked (30 frames), 0.2 s ago"
    assert "seen 0.5 s ago (1)" in lines[1] and all(len(ln) <= 100 for ln in lines)
    assert litter_lines(None, None, 0.0) == []
