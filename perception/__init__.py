"""Robot 1's rope perception: RGB-D frames -> parabola parameters s = (a, b, ψ) (+ c, roll) in frame P.

    from perception.pipeline import RopePipeline
    from perception.kalman import ShapeKalman
    pipe, kf = RopePipeline(settings), ShapeKalman(settings.kalman)   # build once
    est = pipe.process(frame)          # RopeEstimate: t, a, b, c, psi, roll, n_points, ok, endpoints_only, ms, reason
    filtered = kf.update(est)

Modules: settings (every threshold, from the robot config's ``perception:`` key), sources (Frame;
synthetic renderer, recorded .npz, RealSense), segment (HSV), cloud (deprojection, voxels, ellipsoid
gate), plane (planes through the A1-A2 line), fit (exact banded parabola fit), kalman, pipeline,
worker (runs it all in its own thread for the control loop), overlay (figures, .ply export).
Frames and conventions: planner/frames.py and DESIGN.md §2; the measured pitfalls: DESIGN.md §5.
"""
