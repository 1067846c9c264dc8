"""Robot 1's rope perception: RGB-D frames -> parabola parameters s = (a, b, ψ) (+ c, roll) in frame P.

    from perception.pipeline import RopePipeline
    from perception.kalman import ShapeKalman
    pipe, kf = RopePipeline(settings), ShapeKalman(settings.kalman)   # build once
    est = pipe.process(frame)          # RopeEstimate: t, a, b, c, psi, roll, n_points, ok, endpoints_only, ms, reason,
                                       #   low_quality, quality; est.good: ok, from rope points, not low quality
    filtered = kf.update(est)
    pipe.debug.not_rope_mask, pipe.debug.not_rope_points   # what is red but not rope (a litter detector's input)

Modules: settings (every threshold, from the robot config's ``perception:`` key), sources (Frame;
synthetic renderer, the hard test set, recorded .npz, RealSense), segment (HSV), cloud (deprojection,
voxels, ellipsoid gate), classify (rope or not rope: blobs, the water's height, the fit seen in the
image), plane (planes through A1), anchor (the catenary that locates A2), fit (exact banded parabola
fit), track (frame to frame), kalman, pipeline, overlay (figures, .ply export). The runner's worker
is mission.runner_perception.
Frames and conventions: planner/frames.py and DESIGN.md §2; the measured pitfalls: DESIGN.md §5.
"""
