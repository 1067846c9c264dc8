"""An installed (non-editable) package works without the source tree: the wheel carries the shipped
configs (pyproject.toml data-files -> <prefix>/share/litter-rope/config, found by mission/shipped.py)
and `mission simulate --fast` flies from a fresh venv with the shipped field configs (a shipped
scenario resolves by name there too).

The wheel is built by pip with build isolation (as `pip install .` does) and installed with
--no-deps into a new venv; the dependencies (numpy, casadi, open3d, ...) come from this test's own
environment through a .pth path entry, which adds that site-packages folder to sys.path without
running its .pth hooks, so this checkout's editable install is NOT importable there. Slow (~1 min)."""
from __future__ import annotations

import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _run(argv, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=600, **kw)


def test_the_wheel_installed_in_a_fresh_venv_simulates_a_shipped_scenario(tmp_path):
    wheels = tmp_path / "wheels"
    r = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(ROOT)])
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = wheels.glob("litter_rope-*.whl")
    venv = tmp_path / "venv"
    assert _run([sys.executable, "-m", "venv", "--without-pip", str(venv)]).returncode == 0
    py = venv / "bin" / "python"
    r = _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q", str(wheel)])
    assert r.returncode == 0, r.stderr[-3000:]
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    (site / "_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    work = tmp_path / "elsewhere"                  # not the source tree
    work.mkdir()
    where = _run([str(py), "-c", "import mission, mission.shipped as s; print(mission.__file__); print(s.config_dir()); "
                              "print(s.resolve_scenario('water_channel'))"], cwd=work)
    assert where.returncode == 0, where.stderr
    module, configs, scenario = where.stdout.split()
    assert Path(module).is_relative_to(venv) and Path(configs) == venv / "share" / "litter-rope" / "config"
    assert Path(scenario) == Path(configs) / "scenarios" / "water_channel.yaml"

    short = work / "short.yaml"                   # a short flight (the shipped scenarios take a minute)
    short.write_text((ROOT / "tests" / "data" / "sim_channel_short.yaml").read_text())
    r = _run([str(venv / "bin" / "mission"), "simulate", str(short), "--fast", "--no-camera", "--no-figures",
              "--no-progress", "--out", str(work / "out")], cwd=work)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    summary = json.loads((work / "out" / "summary.json").read_text())
    assert summary["outcome"] == "captured"
    assert str(venv / "share" / "litter-rope" / "config" / "robot1.yaml") in r.stdout    # the shipped field config
