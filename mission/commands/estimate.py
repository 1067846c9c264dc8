"""`mission estimate FRAMES.npz`: the rope parabola of every recorded frame, one JSON object per line.

Each line (DESIGN.md §8): {"t", "a", "b", "c", "psi", "roll", "n_points", "ok", "ms"} in frame P
(radians, metres), plus "endpoints_only", "reason" and "filtered" {"a", "b", "psi"} (Kalman filter),
and "litter": the floating litter detected in the frame (perception.litter), one object per piece:
{"t", "xy" [m, world], "cov" [m², the upper triangle xx, xy, yy], "z", "uv" [px], "box", "pixels",
"method" ("depth" or "ray": the camera ray meeting the water), "score"}.
`--overlay DIR` writes the paper's three panels for the chosen frames as PNG (litter boxed, with
where each piece was put on the water); `--ply DIR` the rope point clouds (open3d). The rope length is the file's `rope_length`; `--config robot1.yaml` reads the
robot config's `perception:` settings.

Exit codes: 0 every frame processed (each line says whether its estimate is ok), 1 no frame gave an
ok estimate, 2 bad input (file, key or option named; an --overlay or --ply folder that is a file, cannot
be created or is not writable is refused before the first frame).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from mission.exitcodes import EXIT_FAILED, EXIT_OK
from planner.validate import InputError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("frames", help="recorded frames (.npz, DESIGN.md §8)")
    parser.add_argument("--config", help="YAML file whose 'perception:' key holds the estimator settings")
    parser.add_argument("--overlay", metavar="DIR", help="write three-panel PNGs of the chosen frames here")
    parser.add_argument("--ply", metavar="DIR", help="write the rope point clouds of the chosen frames (.ply) here")
    parser.add_argument("--select", default=None, metavar="LIST",
                        help="frames for --overlay/--ply: comma-separated indices and ranges, e.g. 0,5,10-12 "
                             "(default: the first, the middle and the last)")


def _parse_select(text: str | None, n: int) -> list[int]:
    if text is None:
        return sorted({0, n // 2, n - 1}) if n else []
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                out.update(range(lo, hi + 1))
            else:
                out.add(int(part))
        except ValueError:
            raise InputError(f"must be indices and ranges like 0,5,10-12, got {text!r}", "--select") from None
    bad = [i for i in out if not 0 <= i < n]
    if bad:
        raise InputError(f"frame {bad[0]} does not exist (the file has {n} frames)", "--select")
    return sorted(out)


def run(args: argparse.Namespace) -> int:
    from perception.kalman import ShapeKalman
    from perception.litter import detector_for
    from perception.pipeline import RopePipeline
    from perception.settings import PerceptionSettings
    from perception.sources.recorded import RecordedSource

    from mission.outputs import writable_dir

    for option, folder in (("--overlay", args.overlay), ("--ply", args.ply)):
        if folder is not None:
            writable_dir(folder, option)          # before the first frame: exit 2 naming the path
    settings = PerceptionSettings.from_yaml(args.config) if args.config else PerceptionSettings()
    with RecordedSource(args.frames) as source:
        settings = settings.replace(rope_length=source.rope_length)
        pipeline = RopePipeline(settings)
        kalman = ShapeKalman(settings.kalman)
        detector = detector_for(settings)
        chosen = set(_parse_select(args.select, len(source)))
        n_ok = 0
        for i, frame in enumerate(source):
            est = pipeline.process(frame)
            filt = kalman.update(est)
            litter = detector.detect(frame, pipeline.debug)
            record = est.to_json()
            record["filtered"] = {k: record_value(getattr(filt, k)) for k in ("a", "b", "psi")}
            record["litter"] = [d.to_json() for d in litter]
            print(json.dumps(record), flush=True)
            n_ok += bool(est.ok)
            if i in chosen and (args.overlay or args.ply):
                _write_figures(args, i, frame, est, pipeline.debug, litter)
    if len(source) and n_ok == 0:
        print(f"mission estimate: no frame of {args.frames} gave an estimate", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def record_value(v: float):
    import math

    return None if not math.isfinite(v) else float(v)


def _write_figures(args, i, frame, est, debug, litter=()) -> None:
    from perception.overlay import save_overlay, save_ply

    if args.overlay:
        path = save_overlay(Path(args.overlay) / f"frame_{i:05d}.png", frame, est, debug, litter)
        log.info("wrote %s", path)
    if args.ply and len(debug.rope_points):
        path = save_ply(Path(args.ply) / f"frame_{i:05d}.ply", debug.rope_points)
        log.info("wrote %s", path)
