"""The runner's amendment worker and Ctrl-C: a SIGINT to the runner's process group (what Ctrl-C and
the real-time simulation's stop send) must neither kill the worker mid-boot with a KeyboardInterrupt
traceback nor be lost for the runner itself."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow  # spawns a worker process


def test_sigint_while_the_worker_boots_reaches_the_runner_only(tmp_path):
    script = tmp_path / "runner_like.py"
    script.write_text(textwrap.dedent("""
        import os, signal, time
        import psutil
        from mission.runner_amend import AmendmentIntake

        class Link:
            def amendments(self):
                return None

        if __name__ == "__main__":
            got = []
            signal.signal(signal.SIGINT, lambda *a: got.append("SIGINT"))
            intake = AmendmentIntake(1, None)
            intake.start(Link())
            workers = psutil.Process().children(recursive=True)
            os.killpg(os.getpgid(0), signal.SIGINT)        # Ctrl-C: the whole group, worker still booting
            time.sleep(1.5)
            print("alive", all(w.is_running() and w.status() != psutil.STATUS_ZOMBIE for w in workers))
            print("runner got", got)
            intake.sub = None
            intake.close()
    """))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60,
                          start_new_session=True, cwd=os.getcwd())
    assert proc.returncode == 0, proc.stderr
    assert "alive True" in proc.stdout and "runner got ['SIGINT']" in proc.stdout, proc.stdout
    assert "KeyboardInterrupt" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
