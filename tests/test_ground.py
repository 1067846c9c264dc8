"""Ground commands (push, start, abort, status) end to end over real Zenoh: the `mission` CLI runs
in a thread of its own against robot responders built on the real Link in the test; plus the
pure status table and the ground config."""
import asyncio
import json
import threading
import time

import pytest

from mission import cli
from mission.ground import GroundConfig, format_table, status_header, status_reasons, status_rows
from mission.link.messages import Pose, State
from mission.link.receivers import CommandReceiver, PlanReceiver
from mission.link.session import Link
from planner.validate import InputError
from tests.fixtures.zenoh import make_tiny_plan

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("no_thread_leak")]


class Responder:
    """A stand-in for a robot's runner: acknowledges plans, follows prepare/start/abort, publishes
    its State every 50 ms and its Pose. `on_prepare`: "ready" | "aborted" | "stay". `answer`: the
    verdict on a plan (Link.follow_plans), for a runner whose core has not accepted it."""

    def __init__(self, link_net, robot, on_prepare="ready", initial="waiting_takeoff", answer=None):
        self.link_net, self.robot, self.on_prepare, self.answer = link_net, robot, on_prepare, answer
        self.state, self.reason, self.t0, self.refused = initial, "", None, None
        self.link = Link(link_net.settings(f"robot{robot}"), f"robot{robot}")
        self.plans = PlanReceiver(link_net.key, link_net.prefix, parse=None)
        self.commands = CommandReceiver(link_net.key, link_net.prefix)
        self.received = []

    async def __aenter__(self):
        await self.link.__aenter__()
        self.link.follow_plans(self.plans, robot=self.robot, answer=self.answer)
        self.cmds = self.link.commands_raw()
        self.task = asyncio.create_task(self._run())
        return self

    async def __aexit__(self, *exc):
        self.task.cancel()
        await asyncio.gather(self.task, return_exceptions=True)
        await self.link.__aexit__(*exc)

    async def _run(self):
        while True:
            for data in self.cmds.drain():
                v = self.commands.offer(data, time.time())
                if not v.accepted:
                    continue
                cmd = v.message
                self.received.append(cmd.kind)
                if cmd.kind == "abort":
                    self.state, self.reason = "aborted", f"ground: {cmd.reason}"
                elif cmd.kind == "prepare" and self.on_prepare == "ready":
                    self.state = "ready"
                elif cmd.kind == "prepare" and self.on_prepare == "aborted":
                    self.state, self.reason = "aborted", "geofence: start pose outside"
                elif cmd.kind == "prepare" and self.on_prepare == "refuse":
                    # as the runner answers a refused prepare: the command's counter and the reason
                    self.refused, self.reason = cmd.counter, ("prepare refused: separation 0.80 m below "
                                                              "limits.min_separation 0.80 m")
                elif cmd.kind == "start" and self.state == "ready":
                    self.t0 = cmd.t0
            if self.t0 is not None and time.time() >= self.t0 and self.state == "ready":
                self.state = "executing"
            self.link.publish_state(State(robot=self.robot, t=time.time(), state=self.state, reason=self.reason,
                                          # with `answer`, its (stand-in) runner core holds no plan
                                          plan_digest=self.plans.digest if self.answer is None else None,
                                          gps_fix="rtk_fixed", battery_percent=76.0,
                                          flight_mode="OFFBOARD", t0=self.t0, refused=self.refused))
            self.link.publish_pose(Pose(robot=self.robot, t=time.time(), position=[1.0 * self.robot, -2.0, 3.5],
                                        velocity=[0, 0, 0], yaw=0.0, state=self.state, mode="OFFBOARD"))
            await asyncio.sleep(0.05)


async def run_cli(*argv):
    """`mission ARGV...` in its own thread (it runs its own event loop); returns the exit code."""
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("rc", cli.main(list(argv))), name="cli")
    thread.start()
    while thread.is_alive():
        await asyncio.sleep(0.02)
    thread.join()
    return result["rc"]


@pytest.fixture
def ground_yaml(link_net, tmp_path):
    return str(link_net.write_ground_config(tmp_path / "ground.yaml", ack_timeout_s=3.0, ready_timeout_s=2.0,
                                            abort_timeout_s=2.0))


@pytest.fixture
def plan_file(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(make_tiny_plan()))
    return str(path)


async def test_push_start_status_abort(link_net, ground_yaml, plan_file, capsys):
    async with Responder(link_net, 1) as r1, Responder(link_net, 2) as r2:
        assert await run_cli("push", plan_file, "--config", ground_yaml) == cli.EXIT_OK
        out = capsys.readouterr().out
        assert r1.plans.digest == r2.plans.digest and r1.plans.digest in out
        assert "acknowledged by robot1" in out and "robot2" in out

        assert await run_cli("start", "--config", ground_yaml, "--lead", "0.5") == cli.EXIT_OK
        assert "both robots executing since t0" in capsys.readouterr().out
        assert r1.received == ["prepare", "start"] == r2.received
        assert r1.t0 == r2.t0 and r1.state == r2.state == "executing"

        assert await run_cli("status", "--config", ground_yaml, "--once", "--wait", "2") == cli.EXIT_OK
        table = capsys.readouterr().out
        for robot in ("robot1", "robot2"):
            line = next(row for row in table.splitlines() if row.startswith(robot))
            assert "executing" in line and "rtk_fixed" in line and "76 %" in line
        assert f"plan {r1.plans.digest[:12]}" in table and "separation 1.00 m" in table

        assert await run_cli("abort", "--config", ground_yaml, "--reason", "litter caught") == cli.EXIT_OK
        assert "abort confirmed: robot1 aborted, robot2 aborted" in capsys.readouterr().out
        assert r1.reason == "ground: litter caught"


async def test_push_times_out_naming_the_missing_robot(link_net, ground_yaml, plan_file, capsys):
    async with Responder(link_net, 1):
        rc = await run_cli("push", plan_file, "--config", ground_yaml, "--timeout", "1")
    err = capsys.readouterr().err
    assert rc == cli.EXIT_TIMEOUT
    assert "TIMEOUT" in err and "from robot2" in err and "robot2 is not on the link" in err


async def test_robot_with_another_key_refuses_and_push_says_where_to_look(link_net, ground_yaml, plan_file, capsys,
                                                                         tmp_path):
    from mission.link.auth import generate_key_file

    other_key = tmp_path / "other.key"
    generate_key_file(other_key)
    async with Responder(link_net, 1), Responder(link_net, 2) as r2:
        r2.plans.key = bytes.fromhex(other_key.read_text())   # robot 2 was given another key file
        rc = await run_cli("push", plan_file, "--config", ground_yaml, "--timeout", "1")
        assert r2.plans.plan is None
    err = capsys.readouterr().err
    assert rc == cli.EXIT_TIMEOUT
    assert "robot2 is on the link but did not acknowledge: see its log (a different key file" in err
    assert "within 1 s from robot2: " in err                           # robot 1 did acknowledge


async def test_push_to_robots_that_do_not_check_plans_now_says_why(link_net, ground_yaml, plan_file, capsys):
    """Runners check a plan only while waiting (and once the autopilot is ready): a silent robot's
    state says which case it is."""
    silent = lambda digest, counter: None              # noqa: E731 - the runner has not decided
    async with Responder(link_net, 1, initial="waiting_autopilot", answer=silent), \
            Responder(link_net, 2, initial="executing", answer=silent):
        rc = await run_cli("push", plan_file, "--config", ground_yaml, "--timeout", "1")
    err = capsys.readouterr().err
    assert rc == cli.EXIT_TIMEOUT
    assert "within 1 s from robot1 and robot2" in err
    assert "robot1 waits for its autopilot and checks a plan only once the autopilot is ready" in err
    assert "robot2 is executing and checks a new plan only while waiting for a plan or for take-off" in err


async def test_push_rejected_by_one_robot_exits_1_naming_it_and_its_reasons(link_net, ground_yaml, plan_file,
                                                                             capsys):
    from mission.link.messages import PlanAck

    why = ["planned trajectory at t = 1.20 s: position (0.40, 3.00) m outside the geofence polygon"]
    refuse = lambda digest, counter: PlanAck.rejection(2, digest, counter, why)   # noqa: E731
    async with Responder(link_net, 1), Responder(link_net, 2, answer=refuse):
        rc = await run_cli("push", plan_file, "--config", ground_yaml, "--timeout", "5")
    err = capsys.readouterr().err
    assert rc == cli.EXIT_FAILED
    assert "mission push: FAILED: plan" in err and f"robot2 rejected it: {why[0]}" in err
    assert "robot1 accepted it" in err


async def test_start_without_a_robot_on_the_link_times_out_naming_it(link_net, ground_yaml, capsys):
    async with Responder(link_net, 1):
        assert await run_cli("start", "--config", ground_yaml) == cli.EXIT_TIMEOUT
    err = capsys.readouterr().err
    assert "no state from robot2" in err and "is its runner started" in err


async def test_start_fails_or_times_out_with_the_robot_and_its_reason(link_net, ground_yaml, plan_file, capsys):
    async with Responder(link_net, 1) as r1, Responder(link_net, 2, on_prepare="aborted"):
        assert await run_cli("push", plan_file, "--config", ground_yaml) == cli.EXIT_OK
        capsys.readouterr()
        assert await run_cli("start", "--config", ground_yaml) == cli.EXIT_FAILED
        err = capsys.readouterr().err
        assert "robot2 is aborted during prepare: geofence: start pose outside" in err
        assert "start" not in r1.received                   # no start command was sent
    async with Responder(link_net, 1), Responder(link_net, 2, on_prepare="stay"):
        # restarted robots get the plan from nobody (ground gone): start refuses at once
        assert await run_cli("start", "--config", ground_yaml) == cli.EXIT_FAILED
        assert "holds no plan: run mission push first" in capsys.readouterr().err
        assert await run_cli("push", plan_file, "--config", ground_yaml) == cli.EXIT_OK
        capsys.readouterr()
        assert await run_cli("start", "--config", ground_yaml, "--timeout", "0.5") == cli.EXIT_TIMEOUT
        err = capsys.readouterr().err
        assert "robot2 not ready within 0.5 s" in err and "the pilot must take off" in err


async def test_commands_with_bad_input_exit_2(link_net, tmp_path, plan_file, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(json.dumps({"link": {**link_net.link_section("ground"), "lease": 5}}))
    assert await run_cli("status", "--config", str(bad), "--once") == cli.EXIT_BAD_INPUT
    assert "link.lease: unknown key (did you mean 'lease_ms'?)" in capsys.readouterr().err
    good = link_net.write_ground_config(tmp_path / "g.yaml")
    assert await run_cli("push", str(tmp_path / "missing.json"), "--config", str(good)) == cli.EXIT_BAD_INPUT
    assert "missing.json" in capsys.readouterr().err
    nokey = tmp_path / "nokey.yaml"
    nokey.write_text(json.dumps({"link": {**link_net.link_section("ground"), "key_file": "absent.key"}}))
    assert await run_cli("abort", "--config", str(nokey)) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "absent.key: key file not found" in err and "openssl rand -hex 32" in err


def test_ground_config_errors_name_the_key(link_net, tmp_path):
    def load(**link):
        p = tmp_path / "g.yaml"
        p.write_text(json.dumps({"link": {**link_net.link_section("ground"), **link}}))
        return GroundConfig.load(p)

    with pytest.raises(InputError, match=r"link.connect\[1\]: must look like PROTOCOL/ADDRESS:PORT"):
        load(connect=["tcp/127.0.0.1:1", "127.0.0.1:2"])
    with pytest.raises(InputError, match=r"link.listen\[0\]: needs HOST:PORT"):
        load(listen=["tcp/127.0.0.1"])
    with pytest.raises(InputError, match="link.prefix: .* not a valid key prefix"):
        load(prefix="litter/*")
    with pytest.raises(InputError, match="link.tls: tls/ or quic/ endpoints need a tls: section"):
        load(listen=["tls/127.0.0.1:7447"])
    with pytest.raises(InputError, match="link.tls.root_ca: missing"):
        load(tls={"cert": "g.pem", "key": "g-key.pem"})   # (the files themselves are checked at open)
    with pytest.raises(InputError, match="link.lease_ms: must be >= 100"):
        load(lease_ms=10)
    p = tmp_path / "rel.yaml"
    p.write_text("link:\n  listen: [tcp/127.0.0.1:7447]\n  key_file: keys/link.key\nready_timeout_s: 30\n")
    cfg = GroundConfig.load(p)
    assert cfg.link.key_file == tmp_path / "keys" / "link.key" and cfg.ready_timeout_s == 30
    assert cfg.link.prefix == "litter" and cfg.link.lease_ms == 1000 and not cfg.link.multicast_scouting
    zc = cfg.link.to_zenoh_config()
    assert json.loads(zc.get_json("scouting/multicast/enabled")) is False
    assert json.loads(zc.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(zc.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(zc.get_json("mode")) == "peer"


def test_status_rows():
    states = {1: State(robot=1, t=0, state="executing", plan_digest="ab" * 32, gps_fix="rtk_fixed",
                       battery_percent=81.4, t0=1_800_000_000.25),
              2: State(robot=2, t=0, state="aborted", reason="peer silent 2.0 s " + "x" * 200, gps_fix="fix_3d",
                       plan_digest="ab" * 32)}
    poses = {1: Pose(robot=1, t=0, position=[1.234, -5.0, 12.0], velocity=[0, 0, 0], yaw=0, mode="OFFBOARD"),
             2: None}
    rows = status_rows(states, poses, {1: 0.0123, 2: 7.5}, alive={"robot1"})
    assert rows[0] == ("robot1", "up", "executing", "OFFBOARD", "   1.23   -5.00  12.00", "12 ms", "rtk_fixed",
                       "81 %")
    assert rows[1] == ("robot2", "DOWN", "aborted", "-", "-", "7.5 s", "fix_3d", "-")
    never = status_rows({}, {}, {}, alive=())
    assert [r[1] for r in never] == ["never", "never"]
    stale = status_rows({1: states[1]}, {}, {1: 3.0}, alive={"robot1"})
    assert stale[0][1] == "STALE"
    text = format_table(rows)
    lines = text.splitlines()
    assert lines[0].split()[:2] == ["robot", "link"] and set(lines[1]) <= {"-", " "} and len(lines) == 4
    assert lines[2].index("executing") == lines[3].index("aborted")      # columns line up
    # the widest row the table can have fits 100 columns
    widest = status_rows({1: State(robot=1, t=0, state="waiting_autopilot", gps_fix="rtk_float",
                                   battery_percent=100.0)},
                         {1: Pose(robot=1, t=0, position=[-1999.99, -1999.99, 999.99], velocity=[0, 0, 0], yaw=0,
                                  mode="RETURN_TO_LAUNCH")}, {1: 59.9}, alive={"robot1"}, robots=(1,))
    assert max(len(line) for line in format_table(widest + rows).splitlines()) <= 100
    # header: t0 and the plan time in human form, the separation
    poses[2] = Pose(robot=2, t=0, position=[1.234, -3.5, 12.0], velocity=[0, 0, 0], yaw=0)
    head = status_header(states, poses, now=1_800_000_003.75)
    assert head == "plan abababababab   t0 08:00:00.250   plan time 3.5 s   separation 1.50 m"
    assert "starts in 2.0 s" in status_header(states, poses, now=1_800_000_000.25 - 2.0)
    reasons = status_reasons(states)
    assert reasons[0].startswith("robot2: peer silent 2.0 s") and len(reasons[0]) == 100


@pytest.mark.parametrize("suffix", ["", "-sim"])
def test_shipped_configs_form_one_consistent_network(suffix):
    """ground(-sim).yaml and robot{1,2}(-sim).yaml: same prefix and key file; every node connects
    to the other two's listen endpoints (the port; field configs listen on 0.0.0.0)."""
    from pathlib import Path

    from mission.link.settings import LinkSettings
    from planner.validate import Section

    root = Path(__file__).resolve().parent.parent / "config"
    links = {"ground": GroundConfig.load(root / f"ground{suffix}.yaml").link}
    for r in (1, 2):
        section = Section.from_yaml(root / f"robot{r}{suffix}.yaml").section("link")
        links[f"robot{r}"] = LinkSettings.from_section(section)
    assert len({s.prefix for s in links.values()}) == 1
    assert len({s.key_file for s in links.values()}) == 1
    assert len({s.generate_key for s in links.values()}) == 1 and links["ground"].generate_key == (suffix == "-sim")
    port = lambda e: int(e.rsplit(":", 1)[1])
    for node, s in links.items():
        others = [n for n in links if n != node]
        assert sorted(port(e) for e in s.connect) == sorted(port(links[n].listen[0]) for n in others), node
        assert not s.multicast_scouting


def test_cli_process_exits_with_timeout_and_does_not_hang(link_net, tmp_path):
    """A real `mission status --once` process with no robots: exit 3 naming both, and the process
    ends (its Zenoh session is closed)."""
    import subprocess
    import sys
    from pathlib import Path

    cfg = link_net.write_ground_config(tmp_path / "ground.yaml")
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.run([sys.executable, "-m", "mission", "status", "--config", str(cfg), "--once", "--wait", "0.3"],
                          cwd=root, capture_output=True, text=True, timeout=60)
    assert proc.returncode == cli.EXIT_TIMEOUT, proc.stderr
    assert "nothing heard from robot1 and robot2" in proc.stderr
    assert "never" in proc.stdout


def test_live_status_stops_on_ctrl_c(link_net, tmp_path):
    """`mission status` (live table) ends on SIGINT with exit 130, its session closed."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    cfg = link_net.write_ground_config(tmp_path / "ground.yaml", status_period_s=0.1)
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "mission", "status", "--config", str(cfg)], cwd=root,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()          # the first table is out: the link is open
        assert first.strip()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == cli.EXIT_INTERRUPTED, err
    assert "interrupted" in err


async def test_a_refused_prepare_returns_at_once_with_the_reason_and_aborts_both(link_net, tmp_path, plan_file, capsys):
    """Issue 16: `mission start` waited its whole ready_timeout_s (120 s) when a robot had refused."""
    cfg = str(link_net.write_ground_config(tmp_path / "g.yaml", ready_timeout_s=120.0))
    async with Responder(link_net, 1) as r1, Responder(link_net, 2, on_prepare="refuse") as r2:
        assert await run_cli("push", plan_file, "--config", cfg) == cli.EXIT_OK
        capsys.readouterr()
        t = time.monotonic()
        rc = await run_cli("start", "--config", cfg)
        took = time.monotonic() - t
        await asyncio.sleep(0.3)
    err = capsys.readouterr().err
    assert rc == cli.EXIT_FAILED and took < 10.0, (took, err)
    assert "robot2 refused prepare: prepare refused: separation 0.80 m below limits.min_separation" in err
    assert "abort sent to robot1 and robot2" in err
    assert r1.received[-1] == "abort" and r2.received[-1] == "abort" and "start" not in r1.received


async def test_start_names_the_plan_and_refuses_another(link_net, ground_yaml, plan_file, capsys):
    async with Responder(link_net, 1) as r1, Responder(link_net, 2):
        assert await run_cli("push", plan_file, "--config", ground_yaml) == cli.EXIT_OK
        capsys.readouterr()
        assert await run_cli("start", "--config", ground_yaml, "--plan", "0123abcd") == cli.EXIT_FAILED
        assert f"the robots hold plan {r1.plans.digest[:12]}, not the plan 0123abcd" in capsys.readouterr().err
        assert r1.received == []                                       # nothing was sent
        assert await run_cli("start", "--config", ground_yaml, "--plan", r1.plans.digest[:10], "--lead",
                             "0.5") == cli.EXIT_OK
        assert f"starting plan {r1.plans.digest}" in capsys.readouterr().out
    assert await run_cli("start", "--config", ground_yaml, "--plan", "xyz") == cli.EXIT_BAD_INPUT


def test_abort_and_push_run_while_live_status_is_open(link_net, tmp_path, plan_file):
    """Issue 16: with `mission status` open, `mission abort` failed with "Address already in use".
    Real processes, one ground config (which lists a listen endpoint): every ground command is a
    client, so they run side by side."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    cfg = link_net.write_ground_config(tmp_path / "ground.yaml", status_period_s=0.1, abort_timeout_s=1.0,
                                       ack_timeout_s=1.0)
    root = Path(__file__).resolve().parent.parent
    mission = [sys.executable, "-m", "mission"]
    status = subprocess.Popen(mission + ["status", "--config", str(cfg)], cwd=root, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert status.stdout.readline().strip()                       # the live table is up
        for argv in (["abort", "--config", str(cfg)], ["push", plan_file, "--config", str(cfg)]):
            p = subprocess.run(mission + argv, cwd=root, capture_output=True, text=True, timeout=60)
            # no robot is on this link: each command times out naming them (exit 3), not exit 1 on the port
            assert p.returncode == cli.EXIT_TIMEOUT, p.stderr
            assert "Address already in use" not in p.stderr and "robot1" in p.stderr
        assert status.poll() is None                                  # the status is still running
        status.send_signal(signal.SIGINT)
        status.communicate(timeout=30)
    finally:
        if status.poll() is None:
            status.kill()
            status.wait()
