"""HMAC signing, key files, counters and replay guards; the robot-side plan/command receivers."""
import logging
import os
import threading

import pytest

from mission.link import keys
from mission.link.auth import (MIN_KEY_BYTES, AuthError, KeyFileError, MonotonicCounter, ReplayGuard,
                               generate_key_file, load_key, sign, verify)
from mission.link.messages import Command, PlanMessage
from mission.link.receivers import CommandReceiver, PlanReceiver
from tests.fixtures.zenoh import make_tiny_plan

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
KE = "litter/ground/plan"


# -- sign / verify ----------------------------------------------------------------------------------
def test_sign_verify_and_every_way_to_fail():
    import hashlib
    import hmac

    payload = b'{"type":"plan"}'
    data = sign(KEY, KE, payload)
    assert verify(KEY, KE, data) == payload
    # independent reference for the MAC: the hex after the header is HMAC-SHA256(key, ke \0 payload)
    mac_hex = data.split(b"\n")[1].decode()
    assert mac_hex == hmac.new(KEY, KE.encode() + b"\0" + payload, hashlib.sha256).hexdigest()

    tampered = data[:-2] + b"X}"
    cases = {
        "bad signature": [tampered, sign(OTHER, KE, payload), sign(KEY, "pair-b/ground/plan", payload),
                          sign(KEY, "litter/ground/command", payload)],
        "unsigned": [payload, b""],
        "malformed": [b"litter-signed/1\nzz", b"litter-signed/1\n" + b"g" * 64 + b"\n" + payload],
    }
    for reason, items in cases.items():
        for item in items:
            with pytest.raises(AuthError, match=reason):
                verify(KEY, KE, item)


# -- key files ---------------------------------------------------------------------------------------
def test_key_file_errors_name_the_file(tmp_path):
    missing = tmp_path / "none.key"
    with pytest.raises(KeyFileError, match=f"{missing}: key file not found"):
        load_key(missing)
    short = tmp_path / "short.key"
    short.write_text("ab" * 16 + "\n")
    short.chmod(0o600)
    with pytest.raises(KeyFileError, match=f"{short}: key too short: 16 bytes, at least {MIN_KEY_BYTES}"):
        load_key(short)
    nothex = tmp_path / "nothex.key"
    nothex.write_text("correct horse battery staple " * 4)
    nothex.chmod(0o600)
    with pytest.raises(KeyFileError, match=f"{nothex}: not a hex key"):
        load_key(nothex)
    empty = tmp_path / "empty.key"
    empty.write_text("")
    with pytest.raises(KeyFileError, match="empty key file"):
        load_key(empty)


def test_readable_key_file_warns(tmp_path, caplog):
    path = tmp_path / "open.key"
    path.write_text(os.urandom(32).hex())
    path.chmod(0o644)
    with caplog.at_level(logging.WARNING):
        assert len(load_key(path)) == 32
    assert "accessible by group/others" in caplog.text and "chmod 600" in caplog.text
    caplog.clear()
    path.chmod(0o600)
    with caplog.at_level(logging.WARNING):
        load_key(path)
    assert caplog.text == ""


def test_generated_key_race_gives_everyone_the_same_key(tmp_path):
    path = tmp_path / "state" / "sim.key"
    results, keys_seen = [], []
    barrier = threading.Barrier(4)

    def worker():
        barrier.wait()
        results.append(generate_key_file(path))
        keys_seen.append(load_key(path))

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results.count(True) == 1
    assert len(set(keys_seen)) == 1 and len(keys_seen[0]) == 32
    assert (path.stat().st_mode & 0o777) == 0o600
    assert [p.name for p in path.parent.iterdir()] == ["sim.key"]   # no temporary left behind
    assert load_key(path, create=True) == keys_seen[0]              # existing key is never replaced


# -- counters and replay guard ----------------------------------------------------------------------
def test_counter_monotonic_across_restarts_and_clock_steps(tmp_path):
    clock = [10_000_000_000]                       # ns
    path = tmp_path / "link.key.counter"
    c = MonotonicCounter(path, clock=lambda: clock[0])
    seen = [c.next(), c.next()]
    assert seen == [10_000_000, 10_000_001]
    clock[0] = 1_000_000_000                       # the clock is set back by 9 s
    restarted = MonotonicCounter(path, clock=lambda: clock[0])   # a new process
    seen.append(restarted.next())
    clock[0] = 50_000_000_000                      # clock jumps ahead: counter follows it
    seen.append(restarted.next())
    path.unlink()                                  # the counter file is lost: the clock still helps
    clock[0] += 1_000_000_000                      # (a restart takes longer than a microsecond)
    seen.append(MonotonicCounter(path, clock=lambda: clock[0]).next())
    assert all(b > a for a, b in zip(seen, seen[1:])), seen
    assert seen[3] == 50_000_000
    path.write_text("garbage")
    assert MonotonicCounter(path, clock=lambda: clock[0]).next() >= 50_000_000


def test_counter_next_to_key_file(tmp_path):
    c = MonotonicCounter.next_to_key(tmp_path / "k.key")
    v = c.next()
    assert (tmp_path / "k.key.counter").read_text().strip() == str(v)


def test_replay_guard():
    g = ReplayGuard()
    assert g.check(5) is None
    g.accept(5)
    assert "replayed" in g.check(5)
    assert "older" in g.check(4)
    assert g.check(6) is None
    with pytest.raises(ValueError):
        g.accept(5)


# -- robot-side receivers (pure) --------------------------------------------------------------------
def _signed_plan(counter, plan=None, key=KEY, prefix="litter", digest=None):
    plan = plan if plan is not None else make_tiny_plan()
    msg = PlanMessage.create(counter, plan)
    if digest is not None:
        msg = PlanMessage(counter, digest, plan)
    return sign(key, keys.plan(prefix), msg.to_bytes())


def test_plan_receiver_keeps_the_newest_authentic_plan(caplog):
    r = PlanReceiver(KEY, "litter", parse=None)
    plan_a, plan_b = make_tiny_plan(d=1.4), make_tiny_plan(d=1.6)
    first = _signed_plan(10, plan_a)
    assert r.offer(first).accepted and r.counter == 10 and r.plan == plan_a and r.signed == first
    assert r.digest == PlanMessage.create(0, plan_a).digest

    bad = {
        "unsigned": PlanMessage.create(11, plan_b).to_bytes(),
        "bad signature": _signed_plan(11, plan_b, key=OTHER),
        "tampered": first.replace(b'"rate_hz":10.0', b'"rate_hz":20.0'),
        "older": _signed_plan(9, plan_b),
        "replayed": _signed_plan(10, plan_b),
        "digest": _signed_plan(12, plan_b, digest="0" * 64),
        "malformed": sign(KEY, keys.plan("litter"), b'{"type":"plan","v":1,"counter":"x"}'),
        "version": sign(KEY, keys.plan("litter"), b'{"type":"plan","v":99}'),
        "format": _signed_plan(13, {**plan_b, "format": "litter-plan/2"}),
        "other pair": _signed_plan(14, plan_b, prefix="pair-b"),
    }
    for name, data in bad.items():
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            v = r.offer(data)
        assert not v.accepted and v.reason, name
        assert "refused a plan" in caplog.text and "keeping plan" in caplog.text, name
        assert r.counter == 10 and r.plan == plan_a, name       # the previous plan is kept
    assert "older" in r.offer(bad["older"]).reason
    assert "replayed" in r.offer(bad["replayed"]).reason
    assert "unsigned" in r.offer(bad["unsigned"]).reason
    assert "schema version 99" in r.offer(bad["version"]).reason
    # an identical re-delivery is a duplicate, not an attack: no warning
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        v = r.offer(first, source="query")
    assert v.duplicate and not v.accepted and caplog.text == ""
    assert r.offer(_signed_plan(20, plan_b)).accepted and r.plan == plan_b


def test_plan_receiver_refuses_a_plan_the_parser_rejects():
    def parse(plan, source):
        if plan["d"][0] > 1.5:
            raise ValueError(f"{source}: d: out of range")
        return ("parsed", plan["d"][0])

    r = PlanReceiver(KEY, "litter", parse=parse)
    assert r.offer(_signed_plan(1, make_tiny_plan(d=1.4))).accepted and r.plan == ("parsed", 1.4)
    v = r.offer(_signed_plan(2, make_tiny_plan(d=1.8)))
    assert not v.accepted and "invalid plan" in v.reason and "d: out of range" in v.reason
    assert r.plan == ("parsed", 1.4) and r.counter == 1


def _signed_cmd(kind, counter, issued_at, key=KEY, **kw):
    cmd = Command(kind=kind, counter=counter, issued_at=issued_at, **kw)
    return sign(key, keys.command("litter"), cmd.to_bytes())


def test_command_receiver(caplog):
    r = CommandReceiver(KEY, "litter", max_age_s=10.0, max_future_s=2.0)
    now = 1000.0
    assert r.offer(_signed_cmd("prepare", 5, now - 1), now).accepted
    with caplog.at_level(logging.WARNING):
        checks = {
            "replayed": r.offer(_signed_cmd("prepare", 5, now - 1), now),
            "older": r.offer(_signed_cmd("start", 4, now, t0=now + 5), now),
            "stale": r.offer(_signed_cmd("start", 6, now - 11, t0=now + 5), now),
            "future": r.offer(_signed_cmd("start", 7, now + 3, t0=now + 5), now),
            "bad signature": r.offer(_signed_cmd("start", 8, now, key=OTHER, t0=now + 5), now),
            "unsigned": r.offer(Command("start", 9, now, t0=now + 5).to_bytes(), now),
            "malformed": r.offer(sign(KEY, keys.command("litter"), b'{"type":"command","v":1,"kind":"start"}'), now),
        }
    for word, v in checks.items():
        assert not v.accepted and word in v.reason, (word, v.reason)
    assert caplog.text.count("refused a command") == len(checks)
    start = r.offer(_signed_cmd("start", 10, now, t0=now + 5), now)
    assert start.accepted and start.message.t0 == now + 5


def test_abort_is_accepted_out_of_order_but_not_twice():
    r = CommandReceiver(KEY, "litter")
    now = 50.0
    assert r.offer(_signed_cmd("start", 100, now, t0=now + 5), now).accepted
    late_abort = _signed_cmd("abort", 99, now, reason="operator")   # signed earlier by another process
    v = r.offer(late_abort, now)
    assert v.accepted and v.message.reason == "operator"
    again = r.offer(late_abort, now)
    assert not again.accepted and "replayed" in again.reason
    replayed_old = r.offer(_signed_cmd("abort", 98, now - 60), now)          # stale and not newer: a replay
    assert not replayed_old.accepted and "stale" in replayed_old.reason
    assert not r.offer(_signed_cmd("abort", 102, now, key=OTHER), now).accepted  # never unsigned
    # the ground's clock is a minute off: prepare/start are refused, an abort still gets through
    assert not r.offer(_signed_cmd("prepare", 103, now - 60), now).accepted
    assert r.offer(_signed_cmd("abort", 104, now - 60, reason="clock off"), now).accepted
    assert r.offer(_signed_cmd("abort", 105, now + 60), now).accepted


# -- replay after a restart (issue 11) ---------------------------------------------------------------
def _restart_plan(key, counter, **kw):
    pk = keys.plan("litter")
    return sign(key, pk, PlanMessage.create(counter, make_tiny_plan(**kw)).to_bytes())


def test_a_restarted_runner_refuses_plans_older_than_it_accepted_before(tmp_path):
    key, guard = os.urandom(32), tmp_path / "robot1-plan.guard"
    old, held = _restart_plan(key, 100, d=1.5), _restart_plan(key, 200)
    first = PlanReceiver(key, "litter", parse=None, guard_file=guard)
    assert first.offer(held).accepted
    restarted = PlanReceiver(key, "litter", parse=None, guard_file=guard)     # a new runner process
    v = restarted.offer(old, "put")
    assert not v.accepted and "older than the accepted one" in v.reason
    # the very plan it held, re-served by its peer after the restart, is taken again
    assert restarted.offer(held, "query").accepted and restarted.counter == 200
    # ... but not the same counter with another plan
    other = PlanReceiver(key, "litter", parse=None, guard_file=guard)
    assert not other.offer(_restart_plan(key, 200, d=1.6)).accepted


def test_a_restarted_runner_refuses_old_commands_and_a_stale_abort(tmp_path):
    key, guard = os.urandom(32), tmp_path / "robot1-command.guard"
    ck = keys.command("litter")

    def cmd(kind, counter, issued_at):
        return sign(key, ck, Command(kind=kind, counter=counter, issued_at=issued_at).to_bytes())

    captured_abort = cmd("abort", 50, 1000.0)
    first = CommandReceiver(key, "litter", guard_file=guard)
    assert first.offer(cmd("prepare", 60, 1000.0), now=1000.5).accepted
    restarted = CommandReceiver(key, "litter", guard_file=guard)
    v = restarted.offer(captured_abort, now=1016.0)                     # a 16 s old abort
    assert not v.accepted and "stale" in v.reason and "not newer" in v.reason
    fresh = CommandReceiver(key, "litter", guard_file=tmp_path / "never-used.guard")
    v = fresh.offer(captured_abort, now=1016.0)                         # a runner that accepted nothing yet
    assert not v.accepted and "accepted no command yet" in v.reason
    assert fresh.offer(cmd("abort", 70, 1016.0), now=1016.1).accepted  # a fresh abort always holds


def test_an_unreadable_guard_file_is_warned_about_and_replaced(tmp_path, caplog):
    guard = tmp_path / "g.guard"
    guard.write_text("{not json")
    with caplog.at_level(logging.WARNING):
        g = ReplayGuard.persisted(guard)
    assert g.last is None and "unreadable" in caplog.text
    g.accept(7)
    assert ReplayGuard.persisted(guard).last == 7
