"""Process supervision of the real-time simulation (mission.sim.procs), with real processes."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pytest

from mission.sim.procs import Supervisor, describe_exit, tail

pytestmark = pytest.mark.slow  # real processes / MAVSDK / Zenoh sessions / flights

PY = sys.executable


def _script(tmp_path, name: str, body: str):
    path = tmp_path / f"{name}.py"
    path.write_text(textwrap.dedent(body))
    return [PY, str(path)]


def _wait_for(pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return False


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_describe_exit_names_the_signal_or_code():
    p = subprocess.Popen([PY, "-c", "import time; time.sleep(30)"])
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert describe_exit(p.returncode) == "killed by SIGKILL"
    q = subprocess.run([PY, "-c", "raise SystemExit(3)"])
    assert describe_exit(q.returncode) == "exited with code 3"
    assert describe_exit(None) == "still running"


def test_stop_escalates_from_sigint_to_sigterm_to_sigkill(tmp_path):
    polite = _script(tmp_path, "polite", """
        import signal, sys, time
        signal.signal(signal.SIGINT, lambda *a: sys.exit(7))
        print("ready", flush=True)
        time.sleep(60)
    """)
    deaf_to_int = _script(tmp_path, "deaf_int", """
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("ready", flush=True)
        time.sleep(60)
    """)
    stubborn = _script(tmp_path, "stubborn", """
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("ready", flush=True)
        time.sleep(60)
    """)
    with Supervisor(tmp_path / "logs", sigint_timeout=0.5, sigterm_timeout=0.5) as sup:
        for name, argv in (("polite", polite), ("deaf", deaf_to_int), ("stubborn", stubborn)):
            sup.start(name, argv)
        for name in ("polite", "deaf", "stubborn"):
            assert _wait_for(lambda: "ready" in tail(sup.children[name].log_path)), name
        codes = sup.stop_all()
    assert codes["polite"] == 7                       # its own SIGINT handler ran
    assert codes["deaf"] == -signal.SIGTERM
    assert codes["stubborn"] == -signal.SIGKILL
    assert sup.watch() == []                           # asked-for exits are not deaths


def test_an_unexpected_death_is_reported_once_with_its_output(tmp_path):
    crash = _script(tmp_path, "crash", """
        import sys
        print("about to fail: no autopilot", file=sys.stderr, flush=True)
        sys.exit(1)
    """)
    with Supervisor(tmp_path / "logs") as sup:
        sup.start("robot2", crash)
        assert _wait_for(lambda: sup.children["robot2"].returncode is not None)
        dead = sup.watch()
        assert [c.name for c in dead] == ["robot2"]
        assert "exited with code 1" in dead[0].why() and "no autopilot" in dead[0].why()
        assert sup.watch() == []


def test_grandchildren_in_the_group_are_stopped_too(tmp_path):
    parent = _script(tmp_path, "parent", """
        import subprocess, sys, time
        c = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        print("child", c.pid, flush=True)
        time.sleep(60)
    """)
    with Supervisor(tmp_path / "logs", sigint_timeout=1.0) as sup:
        child = sup.start("parent", parent)
        assert _wait_for(lambda: "child" in tail(child.log_path))
        grandchild = int(tail(child.log_path).split()[-1])
        assert os.getpgid(grandchild) == child.pid    # its own group, shared with what it starts
        sup.stop("parent")
    assert _wait_for(lambda: _gone(grandchild), 5.0)


def test_children_die_with_a_supervisor_killed_by_sigkill(tmp_path):
    """The orchestrator itself SIGKILLed: the death signal still stops its children."""
    orchestrator = _script(tmp_path, "orch", f"""
        import sys, time
        sys.path.insert(0, {str(os.getcwd())!r})
        from pathlib import Path
        from mission.sim.procs import Supervisor
        sup = Supervisor(Path({str(tmp_path / 'logs')!r}))
        c = sup.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
        print("child", c.pid, flush=True)
        time.sleep(60)
    """)
    out = tmp_path / "orch.out"
    with open(out, "w") as f:
        p = subprocess.Popen(orchestrator, stdout=f, stderr=subprocess.STDOUT)
    try:
        assert _wait_for(lambda: "child" in out.read_text())
        pid = int(out.read_text().split()[-1])
        assert _wait_for(lambda: psutil.Process(pid).cmdline()[-1].endswith("time.sleep(60)"))
        p.kill()
        p.wait()
        assert _wait_for(lambda: _gone(pid), 5.0)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_start_refuses_a_second_child_of_the_same_name(tmp_path):
    with Supervisor(tmp_path / "logs", sigint_timeout=0.5) as sup:
        sup.start("world", [PY, "-c", "import time; time.sleep(30)"])
        with pytest.raises(RuntimeError, match="already running"):
            sup.start("world", [PY, "-c", "pass"])


def test_a_child_already_sent_sigint_is_not_sent_it_again(tmp_path):
    """The real-time run sends SIGINT to both runners, then stops them one by one. A runner that
    finished its clean stop has its default SIGINT back: a second SIGINT would kill it mid-exit
    ("killed by SIGINT" instead of its own exit code 130), as CI saw once."""
    once = _script(tmp_path, "once", """
        import signal, sys, time
        def first(*a):
            signal.signal(signal.SIGINT, signal.SIG_DFL)    # a second one would kill us
            time.sleep(1.0)                                  # the clean stop takes a while
            sys.exit(130)
        signal.signal(signal.SIGINT, first)
        print("ready", flush=True)
        time.sleep(60)
    """)
    with Supervisor(tmp_path / "logs", sigint_timeout=5.0) as sup:
        sup.start("robot2", once)
        assert _wait_for(lambda: "ready" in tail(sup.children["robot2"].log_path))
        sup.send("robot2", signal.SIGINT)
        time.sleep(0.2)
        assert sup.stop("robot2") == 130
