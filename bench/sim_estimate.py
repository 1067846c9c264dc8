"""The estimator in the loop: one flight with the camera and the rope estimator, one with a perfect
estimate, the same scenario, configs and seed; is the true rope as close to the plan? (issue 14)

    .venv/bin/python bench/sim_estimate.py [SCENARIO] [--fast] [--out DIR]

Runs `mission simulate` twice, as `make simulate` does (the shipped field configs, real time; with
``--fast`` the in-process fast simulation instead):

- camera     the scenario as it is: robot 1's synthetic camera and perception.pipeline.RopePipeline;
- perfect    the same scenario with ``simulation.camera`` {enabled: false, estimate_noise 0}: the servo
             is given the exact shape of the true rope (mission.servo_model) at the camera's rate.

Prints from each summary.json the estimate's error (estimate_error.a_rms, relative to the true
rope's mean a) and the true rope's error to the plan (shape_error.a_rms), then one verdict line.
Targets: the estimate's a RMS ≤ 2 % of the mean a, and the camera flight's shape error ≤ the perfect
flight's + 2 % of the mean a. A real-time flight takes ~40 s (two of them ~1.5 min).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
EST_TARGET = 0.02  # estimate_error.a_rms / mean a
SHAPE_MARGIN = 0.02  # shape error (camera) - shape error (perfect), / mean a


def perfect_scenario(path: Path, out: Path) -> Path:
    """A copy of the scenario whose camera is off with a noise-free estimate (the simulation's exact model)."""
    doc = yaml.safe_load(path.read_text())
    sim = doc.setdefault("simulation", {}) or {}
    doc["simulation"] = sim
    cam = dict(sim.get("camera") or {})
    cam.update(enabled=False, estimate_noise={"a": 0.0, "b": 0.0, "psi": 0.0})
    sim["camera"] = cam
    dest = out / f"{path.stem}_perfect.yaml"
    dest.write_text(yaml.safe_dump(doc, sort_keys=False))
    return dest


def fly(scenario: Path, out: Path, fast: bool) -> dict:
    cmd = [str(ROOT / ".venv" / "bin" / "mission") if (ROOT / ".venv" / "bin" / "mission").exists() else "mission",
           "simulate", str(scenario), "--robot1", str(ROOT / "config/robot1.yaml"),
           "--robot2", str(ROOT / "config/robot2.yaml"), "--ground", str(ROOT / "config/ground.yaml"),
           "--out", str(out), "--no-figures"]
    if fast:
        cmd.append("--fast")
    print("  $", " ".join(cmd), flush=True)
    proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    summary = out / "summary.json"
    if not summary.is_file():
        sys.exit(f"mission simulate failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}")
    return json.loads(summary.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "config/scenarios/water_channel.yaml"))
    ap.add_argument("--fast", action="store_true", help="the fast simulation instead of the real-time one")
    ap.add_argument("--out", type=Path, default=None, help="keep both flights' outputs here (default: a temporary folder)")
    args = ap.parse_args()
    scenario = Path(args.scenario).resolve()
    with tempfile.TemporaryDirectory(prefix="sim_estimate_") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        print(f"estimator in the loop: {scenario.name}, {'fast' if args.fast else 'real-time'} simulation")
        cam = fly(scenario, out / "camera", args.fast)
        per = fly(perfect_scenario(scenario, out), out / "perfect", args.fast)
    est, shape_c, shape_p = cam["estimate_error"], cam["shape_error"]["a_rms"], per["shape_error"]["a_rms"]
    a_mean = est.get("a_mean") or per["estimate_error"].get("a_mean")
    rel = est["a_rms"] / a_mean
    excess = (shape_c - shape_p) / a_mean
    counts = est.get("estimates") or {}
    print(f"  camera : estimate a RMS {est['a_rms']:.4f} 1/m = {100 * rel:.2f} % of mean a {a_mean:.3f} 1/m; "
          f"psi RMS {est['psi_rms_deg']:.3f} deg; frames {counts.get('frames', 'n/a')}, good {counts.get('good', 'n/a')}, "
          f"endpoints-only {counts.get('endpoints_only', 'n/a')}, low quality {counts.get('low_quality', 'n/a')}; "
          f"outcome {cam['outcome']}")
    print(f"  camera : true shape to plan a RMS {shape_c:.4f} 1/m ({100 * shape_c / a_mean:.2f} %)")
    print(f"  perfect: true shape to plan a RMS {shape_p:.4f} 1/m ({100 * shape_p / a_mean:.2f} %); outcome {per['outcome']}")
    ok = rel <= EST_TARGET and excess <= SHAPE_MARGIN
    # a flight stopped early (an abort, e.g. a control loop starved on a loaded machine) is not the plan's
    # whole flight: its figures cover only part of it
    stopped = [f"{name} stopped at {f['aborts'][0]['t']:.1f} s ({f['aborts'][0]['reason']})"
               for name, f in (("camera", cam), ("perfect", per)) if f.get("aborts")]
    print(f"VERDICT {'PASS' if ok else 'FAIL'}{' (INCOMPLETE: ' + '; '.join(stopped) + ')' if stopped else ''}: "
          f"estimate a RMS {100 * rel:.2f} % of mean a (target <= {100 * EST_TARGET:.0f} %); "
          f"shape error camera - perfect {100 * excess:+.2f} % of mean a (target <= +{100 * SHAPE_MARGIN:.0f} %)")
    return 0 if ok and not stopped else 1


if __name__ == "__main__":
    sys.exit(main())
