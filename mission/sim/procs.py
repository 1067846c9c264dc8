"""Process supervision for the real-time simulation: start children, watch them, stop them all.

Every child runs in its own process group (so a Ctrl-C on the terminal reaches only the
orchestrator, which then stops the children in order, and so a stop reaches a child's own
children too) and is started through this module's exec shim (``python -m mission.sim.procs
--exec ARGV...``), which asks Linux to send the child SIGTERM when the orchestrator dies
(``prctl(PR_SET_PDEATHSIG)``), then execs the real program. Nothing is left behind even when the
orchestrator itself is killed with SIGKILL. (A ``preexec_fn`` would do the same without the shim,
but it is unsafe in a process that runs threads, and Zenoh's are always running.)

Stopping a child escalates: SIGINT (the runners' clean stop: HOLD, tell the peer, close the log),
then SIGTERM after `sigint_timeout` seconds, then SIGKILL after `sigterm_timeout` more, each to the
whole process group; `stop_all` stops children in the given order, waits for each, and reports
how each ended. `watch` returns the children that died although nobody asked them to, with the
reason (exit code or signal, and the last lines of their log) — the orchestrator then stops the rest.

    with Supervisor(run_dir / "logs") as sup:
        sup.start("world", [sys.executable, "-m", "mission.sim.world_process", ...])
        ...
        for death in sup.watch(): ...
    # leaving the block stops every child that is still running
"""
from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional, Sequence

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
_PARENT_ENV = "MISSION_SIM_SUPERVISOR_PID"


def describe_exit(returncode: Optional[int]) -> str:
    """A person's description of a `Popen.returncode` (negative = killed by that signal)."""
    if returncode is None:
        return "still running"
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"killed by {name}"
    return f"exited with code {returncode}"


def tail(path: Path, lines: int = 5, max_bytes: int = 8192) -> str:
    """The last `lines` non-empty lines of a text file ('' when missing)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - max_bytes))
            text = f.read().decode(errors="replace")
    except OSError:
        return ""
    rows = [r for r in text.splitlines() if r.strip()]
    return "\n".join(rows[-lines:])


@dataclass
class Child:
    """One supervised process."""
    name: str
    argv: list[str]
    popen: subprocess.Popen
    log_path: Path
    started: float = field(default_factory=time.monotonic)
    stopping: bool = False            # a stop was asked for: its exit is expected
    reported: bool = False            # its unexpected death was already returned by watch()
    sent: set = field(default_factory=set)   # signals already sent: a stop does not send one twice

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> Optional[int]:
        return self.popen.poll()

    def why(self) -> str:
        """How it ended, with the end of its log."""
        text = f"{self.name} {describe_exit(self.returncode)}"
        last = tail(self.log_path)
        return text + (f"; last output:\n{last}" if last else "")


class Supervisor:
    """Starts children in their own process groups and never leaves one behind (context manager).

    Call `start` from the main thread: Linux sends the death signal when the *thread* that started
    a child ends, so a child started from a worker thread would be stopped with that thread."""

    def __init__(self, log_dir: Path, env: Optional[dict] = None, sigint_timeout: float = 8.0,
                 sigterm_timeout: float = 3.0):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.sigint_timeout, self.sigterm_timeout = float(sigint_timeout), float(sigterm_timeout)
        self.children: dict[str, Child] = {}

    # -- starting -------------------------------------------------------------------------------
    def start(self, name: str, argv: Sequence[str], cwd: Optional[Path] = None,
              env: Optional[dict] = None) -> Child:
        """Start `argv` as child `name` (stdout+stderr to ``log_dir/name.log``)."""
        if name in self.children and self.children[name].returncode is None:
            raise RuntimeError(f"child {name!r} is already running (pid {self.children[name].pid})")
        log_path = self.log_dir / f"{name}.log"
        full = [sys.executable, "-m", "mission.sim.procs", "--exec", *argv]
        run_env = dict(self.env)
        run_env.update(env or {})
        run_env[_PARENT_ENV] = str(os.getpid())
        # start_new_session: setsid() in the child before exec (no Python preexec_fn), so the child
        # leads a new process group (pgid = its pid, what send/killpg use) in a session of its own;
        # not process_group=0, which Popen accepts only from Python 3.11.
        with open(log_path, "ab") as out:
            popen = subprocess.Popen(full, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                     cwd=cwd, env=run_env, start_new_session=True, close_fds=True)
        child = Child(name, list(argv), popen, log_path)
        self.children[name] = child
        log.debug("started %s (pid %d): %s", name, popen.pid, " ".join(argv))
        return child

    # -- watching -------------------------------------------------------------------------------
    def watch(self) -> list[Child]:
        """Children that ended without being asked to (each returned once)."""
        dead = []
        for c in self.children.values():
            if not c.stopping and not c.reported and c.returncode is not None:
                c.reported = True
                dead.append(c)
        return dead

    def running(self) -> list[str]:
        return [n for n, c in self.children.items() if c.returncode is None]

    # -- stopping -------------------------------------------------------------------------------
    def send(self, name: str, sig: int) -> None:
        """Send `sig` to the child's whole process group (no-op when it already ended)."""
        c = self.children[name]
        if c.returncode is not None:
            return
        c.sent.add(sig)
        try:
            os.killpg(c.pid, sig)
        except ProcessLookupError:
            pass

    def kill(self, name: str) -> None:
        """SIGKILL the child's group now (fault injection: its exit then counts as unexpected)."""
        self.send(name, signal.SIGKILL)
        self.children[name].popen.wait()

    def stop(self, name: str, sig: int = signal.SIGINT) -> Optional[int]:
        """Stop one child: `sig`, then SIGTERM, then SIGKILL, waiting between; returns its exit code."""
        c = self.children[name]
        c.stopping = True
        if c.returncode is None:
            steps = [(sig, self.sigint_timeout)]
            if sig != signal.SIGTERM:
                steps.append((signal.SIGTERM, self.sigterm_timeout))
            steps.append((signal.SIGKILL, 5.0))
            for s, timeout in steps:
                # a second SIGINT would land after the child's clean stop removed its handler and
                # kill it mid-exit (Python re-raises an uncaught KeyboardInterrupt as SIGINT)
                if s not in c.sent or s == signal.SIGKILL:
                    self.send(name, s)
                try:
                    c.popen.wait(timeout)
                    break
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop within %.1f s of %s", name, timeout, signal.Signals(s).name)
        self._reap_group(c)
        return c.returncode

    def stop_all(self, order: Iterable[str] = (), sig: int = signal.SIGINT) -> dict[str, Optional[int]]:
        """Stop the children in `order` first, then any others, one after the other."""
        names = [n for n in order if n in self.children]
        names += [n for n in self.children if n not in names]
        return {n: self.stop(n, sig) for n in names}

    def _reap_group(self, c: Child) -> None:
        """The group may hold grandchildren (a process the child started): end them too."""
        try:
            os.killpg(c.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


def _exec(argv: list[str]) -> None:
    """The shim: die with the parent, then become `argv`."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the orchestrator's own stop still applies
        pass
    parent = os.environ.pop(_PARENT_ENV, None)
    if parent is not None and os.getppid() != int(parent):   # it died before prctl took effect
        sys.exit(1)
    os.execvp(argv[0], argv)


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] != "--exec":
        print("usage: python -m mission.sim.procs --exec PROGRAM [ARGS...]", file=sys.stderr)
        sys.exit(2)
    _exec(sys.argv[2:])
