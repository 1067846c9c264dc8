"""The one mapping from a runner's stop cause and the signal it got to its process exit code."""
import json

from mission import cli
from mission.exitcodes import ExitCode, StopCause, runner_exit_code


def test_exit_codes_are_the_documented_numbers_and_the_cli_re_exports_them():
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 130]
    assert (cli.EXIT_OK, cli.EXIT_FAILED, cli.EXIT_BAD_INPUT, cli.EXIT_TIMEOUT, cli.EXIT_INTERRUPTED) == tuple(ExitCode)


def test_runner_exit_code():
    assert runner_exit_code(StopCause.AUTOPILOT, None) == 3
    assert runner_exit_code(StopCause.AUTOPILOT, "SIGINT") == 3     # the autopilot's silence says more
    assert runner_exit_code(StopCause.STOP_REQUESTED, "SIGINT") == 130
    assert runner_exit_code(StopCause.STOP_REQUESTED, "SIGTERM") == 0
    assert runner_exit_code(StopCause.STOP_REQUESTED, None) == 0  # --stop-after


def test_stop_cause_reads_as_its_text():
    assert StopCause.STOP_REQUESTED == "stop requested"
    assert StopCause.AUTOPILOT.text("no heartbeat within 1 s") == "autopilot: no heartbeat within 1 s"
    assert not StopCause.NONE and StopCause.NONE.text() == ""
    assert json.dumps({"stop": StopCause.KILLED}) == '{"stop": "killed"}'
