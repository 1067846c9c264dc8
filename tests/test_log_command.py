"""`mission log`: flight logs written by the real `FlightLog` from the real `RunnerCore`'s records
(driven tick by tick, as tests/test_runner_core.py does), summarised, printed, plotted; crashed
logs, a follower's log and bad inputs."""
import json
import math
import re

import numpy as np
import pytest
from mcap.writer import Writer

from mission import logreport
from mission.cli import EXIT_BAD_INPUT, EXIT_OK, main
from mission.commands.log import CUT_SHORT
from mission.flightlog import FlightLog, read_records
from mission.observation import Abort, Prepare, Start
from mission.runner_core import State
from tests.runner_helpers import LinePlan, correction
from tests.test_runner_core import DT, Harness

T_WALL = 1.7e9 + 0.25            # wall clock of the first tick [s]
ESTIMATE_EVERY = 3               # ticks per estimate (~16.7 Hz at 50 Hz)


def _fly(path, robot: int, abort_after: int | None, leader: bool):
    """Drive a RunnerCore from the pilot's hand-over to executing (a refused start on the way) and
    either abort `abort_after` ticks into executing or fly to finished; log every decision with
    FlightLog (leader: also the shell's estimate and servo records). Returns what was written."""
    h = Harness(plan=LinePlan(duration=3.0), robot=robot,
                position=(-0.4, 0.75, 2.0) if robot == 1 else (-0.4, -0.75, 2.0),
                peer_position=(-0.4, -0.75, 2.0) if robot == 1 else (-0.4, 0.75, 2.0))
    h.t = T_WALL
    rng = np.random.default_rng(robot)
    est, servo = [], []
    with FlightLog(path, monotonic=lambda: h.t, fsync_interval=None,
                   metadata={"robot": robot, "role": "leader" if leader else "follower"}) as flog:
        def tick(commands=()):
            if h.core.state is State.EXECUTING:      # wind: a varying tracking error, a servo correction
                h.offset = rng.normal(0.0, 0.05, 3)
                h.corr = correction(np.array([0.2, -0.1, 0.0]) + rng.normal(0.0, 0.02, 3))
            d = h.step(commands)
            t = h.decisions[-1][0]
            flog.log_many(t, d.log)
            if leader and len(h.decisions) % ESTIMATE_EVERY == 0:
                ok = bool(rng.random() > 0.2)
                rec = {"t": t - 0.03, "a": 0.5 + 0.01 * rng.normal(), "b": 1.4, "c": 0.0,
                       "psi": 0.02 * rng.normal(), "roll": 0.0, "ok": ok, "endpoints_only": bool(rng.random() < 0.3),
                       "n_points": 300, "ms": float(rng.uniform(8, 20)), "reason": "" if ok else "too few points"}
                flog.log("estimate", t, rec)
                est.append((t, d.state, rec))
                if d.state is State.EXECUTING:
                    e = rng.normal(0.0, [0.02, 0.05, 0.01]) if ok else np.full(3, np.nan)
                    srec = {"e": e, "v_rel": np.zeros(3), "dp1": np.zeros(3), "dp2": np.zeros(3),
                            "frozen": not ok, "reason": "" if ok else "no estimate", "saturated": False,
                            "s_ref": np.array([0.5, 1.4, 0.0]), "plan_time": t - h.core.t0}
                    flog.log("servo", t, srec)
                    servo.append(e)
            return d

        def until(state):
            for _ in range(2000):
                if tick().state is state:
                    return
            raise AssertionError(f"stuck in {h.core.state}")

        tick()
        tick()
        assert h.core.state is State.WAITING_TAKEOFF
        tick([Start(h.t + 1.0)])                          # refused: not ready yet
        tick([Prepare()])
        until(State.READY)
        tick([Start(h.t + 0.3)])
        until(State.EXECUTING)
        if abort_after is None:
            until(State.FINISHED)
        else:
            for _ in range(abort_after):
                tick()
            tick([Abort("operator: gust over the pond", origin="ground")])
            flog.log("events", h.t, {"kind": "action_failed", "reason": "hold not acknowledged",
                                     "publish": False, "action": "hold"})
        for _ in range(10):
            tick()
        flog.log("run", h.t, {"stop": "signal", "jitter": {"n": 500, "p50_ms": 0.3, "p99_ms": 1.5, "max_ms": 4.0},
                              "tick_time": {"n": 500, "p50_ms": 0.5, "p99_ms": 2.0, "max_ms": 3.0},
                              "skipped": 1, "state": h.core.state.value})
    return h, est, np.array(servo).reshape(-1, 3)


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    leader = d / "robot1-20231114T221320Z.mcap"
    follower = d / "robot2-20231114T221320Z.mcap"
    return {"leader": (leader, *_fly(leader, 1, abort_after=90, leader=True)),
            "follower": (follower, *_fly(follower, 2, abort_after=None, leader=False))}


def _expected_executing(h):
    """Independently of logreport: from the core's decisions, the ticks whose setpoint says
    executing, their |telemetry - setpoint| (same tick), |applied correction| and the window."""
    err, corr, ts = [], [], []
    for t, d in h.decisions:
        recs = dict(d.log)
        if d.state is State.EXECUTING:
            ts.append(t)
            assert recs["setpoint"]["state"] == "executing"
            err.append(np.linalg.norm(np.subtract(recs["telemetry"]["position"], recs["setpoint"]["position"])))
            corr.append(np.linalg.norm(recs["correction"]["applied"]))
    t_end = next(t for t, d in h.decisions if t > ts[-1])     # the tick that left executing
    return np.array(err), np.array(corr), ts[0], t_end


@pytest.mark.slow
def test_leader_summary_matches_the_records_written(flights):
    path, h, est, servo = flights["leader"]
    records = list(read_records(path))
    s = logreport.summarize(records, name=path.name)
    err, corr, t_exec, t_left = _expected_executing(h)
    assert s["robot"] == 1 and s["prefix"] == "robot1" and s["complete"] is True
    assert s["start"] == pytest.approx(T_WALL) and s["duration"] == pytest.approx(records[-1][1] - T_WALL)
    assert s["tracking"]["count"] == err.size > 50
    assert s["tracking"]["rms"] == pytest.approx(np.sqrt(np.mean(err ** 2)), abs=2e-6)
    assert s["tracking"]["max"] == pytest.approx(err.max(), abs=2e-6)
    assert s["correction"]["max"] == pytest.approx(corr.max(), abs=2e-6) and corr.max() > 0.05
    assert s["executing"]["duration"] == pytest.approx(t_left - t_exec, abs=1e-6)
    during = [rec for _, state, rec in est if state is State.EXECUTING]
    assert 0 < len(during) < len(est)                   # estimates before executing are not counted
    e = s["estimate"]
    assert e["count"] == len(during)
    assert e["rate_hz"] == pytest.approx(len(during) / (t_left - t_exec), rel=1e-6)
    assert e["ok_share"] == pytest.approx(np.mean([r["ok"] for r in during]), abs=1e-6)
    assert e["endpoints_only_share"] == pytest.approx(np.mean([r["endpoints_only"] for r in during]), abs=1e-6)
    assert e["median_ms"] == pytest.approx(np.median([r["ms"] for r in during]), abs=1e-6)
    assert np.isnan(servo).any()                        # samples without an estimate are skipped, not zero
    for i, k in enumerate(("a", "b", "psi")):
        assert s["servo"]["error_rms"][k] == pytest.approx(np.sqrt(np.nanmean(servo[:, i] ** 2)), abs=2e-6)
    assert [c["state"] for c in s["states"]] == ["waiting_plan", "waiting_takeoff", "transit", "ready",
                                                  "executing", "aborted"]
    assert s["states"][4]["t"] == pytest.approx(t_exec - T_WALL, abs=1e-6)
    assert s["final_state"] == "aborted"
    assert s["aborts"] == [{"t": pytest.approx(t_left - T_WALL, abs=1e-6), "origin": "ground",
                            "reason": "operator: gust over the pond", "state": "executing"}]
    assert len(s["refused"]) == 1 and s["refused"][0]["command"] == "start"
    assert "not ready" in s["refused"][0]["reasons"][0]
    assert s["action_failures"] == [{"t": pytest.approx(t_left + DT - T_WALL, abs=1e-6), "action": "hold",
                                     "reason": "hold not acknowledged"}]
    assert s["run"]["stop"] == "signal" and s["run"]["jitter"]["p99_ms"] == 1.5


def test_text_shows_timeline_abort_and_numbers_and_json_parses(flights, capsys):
    path, h, _, _ = flights["leader"]
    assert main(["log", str(path)]) == EXIT_OK
    out = capsys.readouterr().out
    s = logreport.summarize(read_records(path), name=path.name)
    exec_t = s["states"][4]["t"]
    assert re.search(rf"^  \s*\+{exec_t:.2f} s  executing\s+\(t0 = {h.core.t0:.3f}\)$", out, re.M), out
    assert re.search(r"^  \s*\+\d+\.\d\d s  aborted\s+\(operator: gust over the pond\)$", out, re.M), out
    assert "from ground in executing: operator: gust over the pond" in out
    assert f"rms {s['tracking']['rms']:.3f} m, max {s['tracking']['max']:.3f} m" in out
    assert "action hold: hold not acknowledged" in out and "stop: signal" in out
    assert CUT_SHORT not in out

    assert main(["log", str(path), str(flights["follower"][0]), "--json"]) == EXIT_OK
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    got = json.loads(lines[0])
    assert got["tracking"]["rms"] == pytest.approx(s["tracking"]["rms"]) and got["tracking"]["rms"] > 0.01
    assert got["aborts"][0]["origin"] == "ground" and json.loads(lines[1])["robot"] == 2


def test_follower_without_estimates_is_summarised(flights, capsys):
    path, h, _, _ = flights["follower"]
    s = logreport.summarize(read_records(path), name=path.name)
    err, corr, _, _ = _expected_executing(h)
    assert s["robot"] == 2 and s["final_state"] == "finished" and s["aborts"] == []
    assert s["estimate"] is None and s["servo"] is None
    assert s["tracking"]["rms"] == pytest.approx(np.sqrt(np.mean(err ** 2)), abs=2e-6)
    assert main(["log", str(path)]) == EXIT_OK
    out = capsys.readouterr().out
    assert re.search(r"^  estimates +none logged$", out, re.M) and "servo error     none logged" in out and re.search(r"finished +\(plan completed\)$", out, re.M)


@pytest.mark.slow
def test_plots_are_written_per_log(flights, tmp_path):
    leader, follower = flights["leader"][0], flights["follower"][0]
    assert main(["log", str(leader), str(follower), "--plots", str(tmp_path / "png")]) == EXIT_OK
    sizes = {p.name: p.stat().st_size for p in (tmp_path / "png").glob("*.png")}
    assert set(sizes) == {f"{leader.stem}-tracking.png", f"{leader.stem}-shape.png", f"{leader.stem}-correction.png",
                          f"{follower.stem}-tracking.png", f"{follower.stem}-correction.png"}
    assert min(sizes.values()) > 10_000, sizes


def test_a_log_cut_short_is_read_to_its_last_complete_record(flights, tmp_path, capsys):
    path = flights["leader"][0]
    full = list(read_records(path))
    data = path.read_bytes()
    cut = tmp_path / path.name
    cut.write_bytes(data[: int(len(data) * 0.7)])      # what a SIGKILL mid-write leaves behind
    part = list(read_records(cut))
    assert 0 < len(part) < len(full) and part == full[: len(part)]
    assert main(["log", str(cut)]) == EXIT_OK
    out = capsys.readouterr().out
    assert CUT_SHORT in out and "no end record" in out
    assert main(["log", str(cut), "--json"]) == EXIT_OK
    got = json.loads(capsys.readouterr().out)
    assert got["complete"] is False and got["run"] is None and got["records"] == len(part)
    # cut right after the last flushed chunk: no footer either
    empty = tmp_path / "robot1-20231114T221321Z.mcap"
    empty.write_bytes(data[:8])
    assert main(["log", str(empty), "--json"]) == EXIT_OK
    got = json.loads(capsys.readouterr().out)
    assert got["complete"] is False and got["records"] == 0 and got["states"] == []


def test_bad_inputs_exit_2_naming_the_path_and_cause(flights, tmp_path, capsys):
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n" * 10)
    other = tmp_path / "other.mcap"                     # an MCAP file, but not JSON messages
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "protobuf", b"")
        cid = w.register_channel("x", "protobuf", sid)
        w.add_message(cid, 1, b"\xff\x00\x81", 1)
        w.finish()
    cases = {tmp_path / "missing.mcap": "file not found", tmp_path: "is a directory",
             text: "not an MCAP file", other: "not a flight log"}
    for path, cause in cases.items():
        assert main(["log", str(path)]) == EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert f"mission log: {path}: " in err and cause in err, err
    # one bad file among good ones: the good ones are still summarised
    assert main(["log", str(tmp_path / "missing.mcap"), str(flights["follower"][0])]) == EXIT_BAD_INPUT
    cap = capsys.readouterr()
    assert "missing.mcap: file not found" in cap.err and re.search(r"finished +\(plan completed\)", cap.out)


def test_summary_of_sparse_records_has_none_not_crash():
    # no state records, a setpoint without telemetry, a telemetry gap larger than the pairing limit
    recs = [("setpoint", 10.0, {"position": [0, 0, 2], "state": "transit"}),
            ("telemetry", 11.0, {"position": [0, 0, 1]})]
    s = logreport.summarize(recs, name="notes.mcap")
    assert s["robot"] is None and s["final_state"] is None and s["executing"] is None and s["tracking"] is None
    assert s["duration"] == 1.0
    # executing to the end of a log cut short; telemetry 0.2 s off is not paired
    recs = [("state", 0.0, {"state": "executing", "previous": "ready", "reason": ""}),
            ("setpoint", 0.0, {"position": [0, 0, 2]}), ("telemetry", 0.0, {"position": [0, 0.3, 2]}),
            ("setpoint", 1.0, {"position": [0, 0, 2]}), ("telemetry", 1.2, {"position": [0, 9, 2]}),
            ("setpoint", 2.0, {"position": [0, 0, None]}), ("telemetry", 2.0, {"position": [0, 0, 2]})]
    s = logreport.summarize(recs, complete=False)
    assert s["tracking"] == {"rms": pytest.approx(0.3), "max": pytest.approx(0.3), "count": 1}
    assert s["executing"]["duration"] == pytest.approx(2.0) and s["estimate"] is None and s["run"] is None
    assert logreport.parse_log_name("robot2-20261214T154217Z-1.mcap") == {"prefix": "robot2", "robot": 2}
    assert math.isclose(logreport.summarize([])["records"], 0)
