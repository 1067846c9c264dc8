"""Sealed telemetry (mission.link.envelope), the clock exchange (mission.link.clock) and the refusal
counts (mission.link.refusals): pure, with injected clocks."""
import json

import pytest

from mission.link.clock import ClockOffset
from mission.link.envelope import Opener, Refused, Sealer
from mission.link.refusals import Refusals, describe

KEY = bytes(range(32))
KE = "litter/robot2/pose"


class Clock:
    def __init__(self, t=1_800_000_000.0):
        self.t = t

    def __call__(self):
        return self.t


def test_sealed_messages_open_once_in_order_and_fresh():
    wall, mono = Clock(), Clock(100.0)
    sealer = Sealer(KEY, clock=wall)
    opener = Opener(KEY, KE, max_age_s=1.0, max_future_s=1.0, clock=wall, mono=mono)
    a, b = sealer.seal(KE, b'{"x":1}'), sealer.seal(KE, b'{"x":2}')
    assert opener.open(a) == (b'{"x":1}', wall.t)
    assert opener.open(b)[0] == b'{"x":2}'
    with pytest.raises(Refused) as e:
        opener.open(a)                                      # a copy: replayed
    assert e.value.kind == "replayed"
    with pytest.raises(Refused) as e:
        opener.open(b'{"type":"pose"}')
    assert e.value.kind == "unsigned"
    with pytest.raises(Refused) as e:
        Opener(bytes(32), KE, clock=wall, mono=mono).open(sealer.seal(KE, b"{}"))
    assert e.value.kind == "forged"                          # another key
    with pytest.raises(Refused) as e:
        opener.open(sealer.seal("litter/robot1/pose", b"{}"))
    assert e.value.kind == "forged"                          # sealed for another key expression
    with pytest.raises(Refused) as e:
        opener.open(b"x" * 5000)
    assert e.value.kind == "oversize"
    old = sealer.seal(KE, b"{}")
    wall.t += 1.5
    with pytest.raises(Refused) as e:
        opener.open(old)
    assert e.value.kind == "stale"
    ahead = Sealer(KEY, clock=lambda: wall.t + 2.0).seal(KE, b"{}")
    with pytest.raises(Refused) as e:
        opener.open(ahead)
    assert e.value.kind == "future" and "clocks disagree" in e.value.detail


def test_a_sender_restarted_with_its_clock_set_back_is_heard_again_after_the_window():
    wall, mono = Clock(), Clock(100.0)
    opener = Opener(KEY, KE, max_age_s=1.0, clock=wall, mono=mono)
    opener.open(Sealer(KEY, clock=wall).seal(KE, b"{}"))
    wall.t -= 0.2                                            # the sender's clock stepped back, it restarted
    restarted = Sealer(KEY, clock=wall)
    with pytest.raises(Refused):
        opener.open(restarted.seal(KE, b"{}"))               # within the window: not after the last
    mono.t += 1.1
    assert opener.open(restarted.seal(KE, b"{}"))[0] == b"{}"


def test_a_stepped_clock_is_told_from_a_replayed_recording():
    """An authentic message refused for its time carries the sender's apparent clock offset only when
    its sequence is new (the sender's clock stepped); an old copy replayed later carries none."""
    wall, mono = Clock(), Clock(100.0)
    sender_clock = Clock(wall.t)
    sealer = Sealer(KEY, clock=sender_clock)
    opener = Opener(KEY, KE, max_age_s=1.0, max_future_s=1.0, clock=wall, mono=mono)
    recorded = sealer.seal(KE, b"{}")
    opener.open(recorded)
    sender_clock.t += 2.0                                   # the sender's clock steps 2 s ahead
    with pytest.raises(Refused) as e:
        opener.open(sealer.seal(KE, b"{}"))
    assert e.value.kind == "future" and e.value.skew == pytest.approx(2.0)
    wall.t += 3.0
    mono.t += 3.0
    with pytest.raises(Refused) as e:
        opener.open(recorded)                               # the recording, 3 s later: no clock to blame
    assert e.value.kind == "stale" and e.value.skew is None


def test_peer_silence_names_the_clocks_when_the_peers_poses_are_refused_for_their_time():
    from mission.safety import PeerWatchdog

    watch = PeerWatchdog(0.3, 0.8)
    assert "clocks" not in watch.check(0.0, True, 0.9).reason
    why = watch.check(0.1, True, 1.0, refused_skew=2.04).reason
    assert "pose stale: its authentic poses are refused for their time" in why and "disagree by +2.0 s" in why
    assert "clocks" not in watch.check(0.2, False, 1.1, refused_skew=2.0).reason   # liveliness lost: a death


def test_sequence_is_monotonic_across_keys_and_restarts():
    wall = Clock()
    s = Sealer(KEY, clock=wall)
    seqs = [int(s.seal(k, b"{}").split(b"\n")[2].split(b" ")[0]) for k in ("a", "b", "a")]
    assert seqs == sorted(seqs) and len(set(seqs)) == 3
    assert seqs[0] == int(wall.t * 1e6)


def test_clock_offset_is_symmetric_and_agreed():
    """Robot B's clock 50 ms ahead of A's, 4 ms one way: both measure it (with opposite signs) and
    agree on one figure."""
    mono = Clock(0.0)
    a, b = ClockOffset(mono=mono), ClockOffset(mono=mono)
    theta, lat = 0.050, 0.004
    t_a = 1000.0                                             # A's clock
    # A sends at t_a; B receives at (t_a + lat) + theta (B's clock), holds 10 ms, sends; A receives
    t2 = t_a + lat + theta
    t3 = t2 + 0.010
    t4 = t3 - theta + lat
    assert a.add(t3, t_a, t3 - t2, t4) == pytest.approx((theta, 2 * lat))
    # and the other way round: B measures A's clock minus its own
    s1 = t3
    r2 = s1 - theta + lat
    r3 = r2 + 0.005
    r4 = r3 + theta + lat
    b.add(r3, s1, r3 - r2, r4, peer_reported=a.measured())
    a.add(t3, t_a, t3 - t2, t4, peer_reported=b.measured())
    assert b.measured() == pytest.approx(-theta)
    assert a.agreed() == pytest.approx(theta) and b.agreed() == pytest.approx(-theta)
    assert a.add(t3, None, None, t4) is None                  # no echo yet: no measurement
    mono.t += 5.0
    assert a.measured() is None                               # samples older than the window are gone


def test_the_least_delayed_exchange_wins():
    c = ClockOffset(mono=Clock(0.0))
    c.add(10.0, 9.9, 0.0, 10.2)                               # delay 0.3, biased
    c.add(10.0, 9.99, 0.0, 10.01)                             # delay 0.02
    assert c.measured() == pytest.approx(((10.0 - 9.99) + (10.0 - 10.01)) / 2)


def test_refusals_are_counted_and_logged_once_per_interval():
    lines, t = [], Clock(0.0)
    r = Refusals(period_s=5.0, clock=t, emit=lines.append)
    for _ in range(312):
        r.add("litter/robot2/pose", "unsigned", "no header")
    for _ in range(4):
        r.add("litter/ground/command", "replayed", "counter 5")
    assert len(lines) == 2                                    # the first of each key, at once
    t.t = 6.0
    r.add("litter/robot2/pose", "replayed", "sequence")
    assert len(lines) == 3 and "refused 312 messages on litter/robot2/pose" in lines[-1]
    assert "311 unsigned, 1 replayed" in lines[-1]
    assert describe(r.take()) == "312 unsigned poses, 4 replayed commands, 1 replayed poses"
    assert r.take() == {}
    assert r.totals["unsigned poses"] == 312
    json.dumps(r.totals)
