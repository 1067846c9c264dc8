"""`mission record -o FRAMES.npz`: record RGB-D frames with poses to a .npz file (DESIGN.md §8).

The output path is checked before the camera opens (exit 2 naming it: a folder, a folder that does not
exist and cannot be created, not writable). Frames are streamed to disk as they arrive
(`perception.sources.npz_stream`: memory stays at about one frame whatever --frames is) with a
progress line on stderr, and the file appears only when complete: Ctrl-C (exit 130) or a failure
leaves no file, and an existing file is replaced only by a complete new one.

Sources:
  synthetic  the renderer (catenary rope, water or grass, litter): a rope of --separation metres at yaw
             --yaw-deg with its hook at --hook, optionally moving with --velocity; for tests, demos and
             estimator tuning.
  realsense  a RealSense camera (optional extra pyrealsense2) on a bench, with static poses given on
             the command line (--robot1, --robot2, --yaw-deg); in flight the runner logs every
             estimate to its flight log, not the frames.
  npz        re-record (e.g. cut with --frames) another recorded file.
"""
from __future__ import annotations

import argparse
import logging
import math

import numpy as np

from mission.exitcodes import EXIT_FAILED, EXIT_OK
from planner.validate import InputError, check_number

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, help="the .npz file to write")
    parser.add_argument("--source", choices=("synthetic", "realsense", "npz"), default="synthetic")
    parser.add_argument("--input", help="the .npz file to read (--source npz)")
    parser.add_argument("--frames", type=int, default=30, help="number of frames (default 30)")
    parser.add_argument("--rate", type=float, default=30.0, help="frame rate [Hz] of the synthetic source")
    parser.add_argument("--config", help="YAML file whose 'perception:' key holds camera and renderer settings")
    parser.add_argument("--rope-length", type=float, default=None, help="rope length [m] (default: config, 2.8)")
    parser.add_argument("--rope-mass", type=float, default=0.25, help="rope mass [kg] (synthetic)")
    parser.add_argument("--attach-offset", type=float, default=0.12, help="z_att [m]: attachment below the robot")
    g = parser.add_argument_group("synthetic scene")
    g.add_argument("--separation", type=float, default=1.5, help="horizontal distance d of the robots [m]")
    g.add_argument("--yaw-deg", type=float, default=0.0, help="rope yaw ψ [deg] (also robot 1's yaw)")
    g.add_argument("--hook", type=float, nargs=3, default=[0.0, 0.0, 0.10], metavar=("X", "Y", "Z"),
                   help="rope middle at the first frame, world [m]")
    g.add_argument("--velocity", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("VX", "VY", "VZ"),
                   help="hook velocity, world [m/s]")
    g.add_argument("--background", choices=("water", "grass"), default="water")
    g.add_argument("--litter", type=float, nargs=3, action="append", default=[], metavar=("X", "Y", "Z"),
                   help="a red litter item on the water, world [m] (repeatable)")
    g.add_argument("--misalign-px", type=int, default=0, help="shift depth against colour by this many pixels")
    g.add_argument("--seed", type=int, default=0)
    r = parser.add_argument_group("realsense (bench)")
    r.add_argument("--robot1", type=float, nargs=3, metavar=("X", "Y", "Z"), help="robot 1 position, world [m]")
    r.add_argument("--robot2", type=float, nargs=3, metavar=("X", "Y", "Z"), help="robot 2 position, world [m]")


def run(args: argparse.Namespace) -> int:
    from mission.outputs import writable_file
    from perception.settings import PerceptionSettings
    from perception.sources.npz_stream import NpzStreamWriter

    out = writable_file(args.output, "--output")       # before the camera opens
    settings = PerceptionSettings.from_yaml(args.config) if args.config else PerceptionSettings()
    n = int(check_number(args.frames, "--frames", min=1, max=100000, integer=True))
    length = settings.rope_length if args.rope_length is None else check_number(args.rope_length, "--rope-length", min=0.1)
    if args.source == "synthetic":
        frames = _synthetic(args, settings, n, length)
    elif args.source == "realsense":
        frames = _realsense(args, settings, n)
    else:
        if not args.input:
            raise InputError("is required with --source npz", "--input")
        from perception.sources.recorded import RecordedSource

        src = RecordedSource(args.input)
        length = src.rope_length if args.rope_length is None else length
        frames = _take(src, n)
    bar = _progress(n)
    try:
        with NpzStreamWriter(out, length) as rec:      # streamed to disk; the file appears only when complete
            for frame in frames:
                rec.add(frame)
                bar(rec.count, rec.bytes)
    except KeyboardInterrupt:
        _end_progress()
        log.warning("interrupted: nothing written to %s", out)
        raise
    except _NoCamera as exc:
        _end_progress()
        log.error("%s", exc)
        return EXIT_FAILED
    _end_progress()
    log.info("wrote %d frames to %s", rec.count, out)
    return EXIT_OK


class _NoCamera(Exception):
    """The RealSense could not be opened."""


def _take(src, n: int):
    with src:
        for _, f in zip(range(n), src):
            yield f


def _progress(total: int):
    """A progress line on stderr: ``record 120/300 frames 110 MB`` (rewritten in place on a terminal,
    every 10 % otherwise)."""
    import sys
    import time

    tty = sys.stderr.isatty()
    state = {"last": 0.0, "step": max(1, total // 10)}

    def update(done: int, nbytes: int) -> None:
        now = time.monotonic()
        line = f"record {done}/{total} frames {nbytes / 1e6:.0f} MB"
        if tty and (now - state["last"] >= 0.1 or done == total):
            sys.stderr.write(f"\r{line}\033[K")
            sys.stderr.flush()
            state["last"] = now
        elif not tty and (done % state["step"] == 0 or done == total):
            print(line, file=sys.stderr, flush=True)

    return update


def _end_progress() -> None:
    import sys

    if sys.stderr.isatty():
        sys.stderr.write("\n")
        sys.stderr.flush()


def _synthetic(args, settings, n: int, length: float):
    from perception.sources.synthetic import SyntheticCamera

    d = check_number(args.separation, "--separation", min=0.05, max=length, min_exclusive=True)
    rate = check_number(args.rate, "--rate", min=0.1, max=1000.0)
    psi = math.radians(check_number(args.yaw_deg, "--yaw-deg", min=-360.0, max=360.0))
    cam = SyntheticCamera(settings)
    rng = np.random.default_rng(args.seed)
    hook0, vel = np.array(args.hook, float), np.array(args.velocity, float)
    return _render(cam, rng, hook0, vel, d, psi, rate, args, n, length)


def _render(cam, rng, hook0, vel, d, psi, rate, args, n: int, length: float):
    """The synthetic frames, one at a time (a generator: the caller streams them to disk)."""
    from perception.sources.synthetic import attachments_for

    for i in range(n):
        t = i / rate
        a1, a2 = attachments_for(hook0 + vel * t, d, psi, length, args.rope_mass)
        T = cam.camera_pose(a1 + np.array([0.0, 0.0, args.attach_offset]), psi)
        yield cam.render(T, a1, a2, length, args.rope_mass, litter=args.litter, background=args.background,
                         t=t, rng=rng, depth_shift_px=(args.misalign_px, 0))


def _realsense(args, settings, n: int):
    from perception.sources import T_world_body
    from perception.sources.realsense import RealSenseSource, RealSenseUnavailable

    if args.robot1 is None or args.robot2 is None:
        raise InputError("--robot1 and --robot2 are required with --source realsense (static bench poses)", "--robot1")
    psi = math.radians(args.yaw_deg)
    p1, p2 = np.array(args.robot1, float), np.array(args.robot2, float)
    down = np.array([0.0, 0.0, args.attach_offset])
    pose = (T_world_body(p1, psi), p1 - down, p2 - down)
    return _stream_realsense(RealSenseSource, RealSenseUnavailable, settings, pose, n)


def _stream_realsense(source_cls, unavailable, settings, pose, n: int):
    try:
        with source_cls(settings, lambda t: pose) as src:
            for _, f in zip(range(n), src):
                yield f
    except unavailable as exc:
        raise _NoCamera(str(exc)) from None
