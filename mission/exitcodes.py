"""What a ``mission`` process ends with, and why a runner stopped.

Exit codes are shared by every sub-command (a field team scripts against them):

    0 success, 1 the operation failed (reason printed), 2 bad input (file, key or argument named),
    3 timeout waiting for a robot or an autopilot, 130 interrupted by Ctrl-C (SIGINT).

A runner (``mission run`` in the field, ``mission.sim.sim_runner`` in the real-time simulation) ends
with a `StopCause`; `runner_exit_code` is the one mapping from it and the signal that stopped the
process to the exit code. Imports nothing: ``mission --help`` and ``mission status`` stay quick.
"""
from __future__ import annotations

import enum
from typing import Optional


class ExitCode(enum.IntEnum):
    OK = 0
    FAILED = 1
    BAD_INPUT = 2
    TIMEOUT = 3
    INTERRUPTED = 130


EXIT_OK = ExitCode.OK
EXIT_FAILED = ExitCode.FAILED
EXIT_BAD_INPUT = ExitCode.BAD_INPUT
EXIT_TIMEOUT = ExitCode.TIMEOUT
EXIT_INTERRUPTED = ExitCode.INTERRUPTED


class StopCause(str, enum.Enum):
    """Why `mission.runner.Runner.run` returned (its `RunSummary.stop_cause`; the detail, e.g. the
    autopilot's error, is in `RunSummary.stop_detail`). A str enum: it compares equal to its value and
    goes into the flight log as that string."""

    NONE = ""                        # still running (never in a summary)
    STOP_REQUESTED = "stop requested"  # the stop event was set: a signal, --stop-after, a test
    CANCELLED = "cancelled"          # the task running the runner was cancelled
    KILLED = "killed"                # fault injection: Runner.kill (no HOLD, no goodbye)
    AUTOPILOT = "autopilot"          # the autopilot did not answer within the connect timeout
    INTERNAL_ERROR = "internal error"  # an unexpected exception: the vehicle was held, `run` raised it

    def text(self, detail: str = "") -> str:
        """`'autopilot: no heartbeat within 3 s'`, `'stop requested'`."""
        return f"{self.value}: {detail}" if detail else self.value


def runner_exit_code(cause: StopCause, signal_name: Optional[str] = None) -> ExitCode:
    """The exit code of a runner process that stopped with `cause`, after the first signal it
    received (`'SIGINT'`, `'SIGTERM'` or None): 3 the autopilot was silent, 130 Ctrl-C, else 0."""
    if cause is StopCause.AUTOPILOT:
        return ExitCode.TIMEOUT
    if cause is StopCause.INTERNAL_ERROR:
        return ExitCode.FAILED
    if signal_name == "SIGINT":
        return ExitCode.INTERRUPTED
    return ExitCode.OK
