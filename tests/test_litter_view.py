"""The fast simulation's litter detector (mission/sim/litter_view.py): robot 1's camera frustum from
the configured mount and intrinsics, pieces hidden under the rope, on the hooks or out of range, and
the located position's noise against its stated covariance."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mission.sim.litter_view import LitterView, LitterViewSettings
from perception.settings import camera_transform

K = np.array([[307.5, 0.0, 160.0], [0.0, 307.5, 120.0], [0.0, 0.0, 1.0]])     # 320x240, the field's FOV
P1 = np.array([0.0, 0.5, 1.4])            # robot 1, 1.4 m up, facing +x: its camera looks right (-y), 45° down


def view(**kw) -> LitterView:
    return LitterView(LitterViewSettings(**kw), camera_transform(), K, 320, 240, radius=0.1)


def test_a_piece_on_the_optical_axis_is_seen_and_one_behind_or_beside_is_not():
    v = view()
    T = v.camera_pose(P1, 0.0)
    cam = T[:3, 3]
    axis = T[:3, 2]                                      # optical axis in W: to the right and down
    assert axis[1] < 0 and axis[2] < 0 and abs(axis[0]) < 1e-9
    on_axis = cam + axis * (-cam[2] / axis[2])           # where it meets the water
    assert on_axis[2] == pytest.approx(0.0, abs=1e-12)
    no_rope = np.zeros((0, 3))
    assert v.visible(T, on_axis, no_rope)[0]
    assert not v.visible(T, on_axis + [0.0, 2 * (P1[1] - on_axis[1]), 0.0], no_rope)[0]   # mirrored: behind it
    assert not v.visible(T, on_axis + [3.0, 0.0, 0.0], no_rope)[0]     # 3 m ahead: outside the 55° view
    # the horizontal half field of view is atan(160 / 307.5) = 27.5° about the axis (slant range)
    rng = float(np.linalg.norm(on_axis - cam))
    half = math.atan(160 / 307.5)
    inside = on_axis + [0.9 * rng * math.tan(half), 0.0, 0.0]
    outside = on_axis + [1.1 * rng * math.tan(half), 0.0, 0.0]
    assert v.visible(T, inside, no_rope)[0] and not v.visible(T, outside, no_rope)[0]


def test_max_range_limits_what_is_seen():
    v = view(max_range=1.5)
    T = v.camera_pose(P1, 0.0)
    cam, axis = T[:3, 3], T[:3, 2]
    p = cam + axis * (-cam[2] / axis[2])
    seen, r = v.visible(T, p, np.zeros((0, 3)))
    assert r > 1.5 and not seen
    assert view(max_range=r + 0.01).visible(T, p, np.zeros((0, 3)))[0]


def test_a_piece_under_the_rope_is_hidden():
    v = view()
    T = v.camera_pose(P1, 0.0)
    cam, axis = T[:3, 3], T[:3, 2]
    p = cam + axis * (-cam[2] / axis[2])
    mid = 0.5 * (cam + p)                                   # a rope across the line of sight, half-way
    rope = np.linspace(mid - [1.0, 0, 0], mid + [1.0, 0, 0], 41)
    assert not v.visible(T, p, rope)[0]
    assert v.visible(T, p, rope + [0.0, 0.0, 0.3])[0]        # lifted 30 cm: no longer in the way
    assert v.visible(T, p, rope * [1, 1, 0] + [0, 0, -1.0])[0]   # behind the piece (below the water): not in the way


def test_sightings_skip_pieces_on_the_hooks_and_the_noise_matches_the_stated_covariance():
    v = view(detect_prob=1.0, sigma_base=0.05, sigma_per_m=0.02)
    T = v.camera_pose(P1, 0.0)
    cam, axis = T[:3, 3], T[:3, 2]
    p = cam + axis * (-cam[2] / axis[2])
    rng = np.random.default_rng(0)
    err = np.array([0.1, -0.2, 0.0])                        # robot 1's GPS error moves the located piece
    xs = []
    for _ in range(3000):
        s = v.sightings(T, [p, p + [0.2, 0, 0]], [False, True], np.zeros((0, 3)), err, 0.02, rng)
        assert [x.piece for x in s] == [0]                  # the caught one hangs on the rope: not reported
        xs.append(s[0].xy)
    xs = np.array(xs)
    sigma = 0.05 + 0.02 * float(np.linalg.norm(p - cam))
    np.testing.assert_allclose(xs.mean(axis=0), p[:2] + err[:2], atol=0.005)
    np.testing.assert_allclose(xs.std(axis=0), [sigma, sigma], rtol=0.06)
    np.testing.assert_allclose(s[0].cov, (sigma ** 2 + 0.02 ** 2) * np.eye(2))


def test_detection_probability_is_per_frame():
    v = view(detect_prob=0.3)
    T = v.camera_pose(P1, 0.0)
    cam, axis = T[:3, 3], T[:3, 2]
    p = cam + axis * (-cam[2] / axis[2])
    rng = np.random.default_rng(1)
    n = sum(len(v.sightings(T, [p], [False], np.zeros((0, 3)), np.zeros(3), 0.0, rng)) for _ in range(4000))
    assert n / 4000 == pytest.approx(0.3, abs=0.03)
