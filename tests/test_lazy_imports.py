"""What the quick commands import (a Raspberry Pi pays ~0.1 s per large library): `mission --help`
and `mission status --help` import neither numpy nor asyncio, `mission status` no numpy, and
`mission plan` of a scenario without waypoints no scipy. Checked in fresh interpreters."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tests" / "data" / "grass_straight-short.yaml"


def _modules_after(code: str) -> set:
    out = subprocess.run([sys.executable, "-c", code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120, check=True).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


@pytest.mark.parametrize("argv", [["--help"], ["status", "--help"]])
def test_help_imports_no_numpy_no_asyncio(argv):
    mods = _modules_after(f"import contextlib, io\nfrom mission.cli import main\n"
                          f"with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
                          f"    main({argv!r})")
    assert "numpy" not in mods and "asyncio" not in mods and "zenoh" not in mods


def test_status_reads_its_config_and_opens_the_link_without_numpy():
    mods = _modules_after("import mission.commands.status, mission.ground, mission.link.session\n"
                          "mission.ground.GroundConfig.load('config/ground-sim.yaml')")
    assert "numpy" not in mods and "zenoh" in mods


@pytest.mark.slow
def test_plan_of_lines_and_arcs_does_not_import_scipy(tmp_path):
    text = SCENARIO.read_text()
    assert "waypoints" not in text
    mods = _modules_after(f"from mission.cli import main\n"
                          f"assert main(['plan', {str(SCENARIO)!r}, '-o', {str(tmp_path / 'p.json')!r}]) == 0")
    assert "casadi" in mods and not any(m == "scipy" or m.startswith("scipy.") for m in mods)
