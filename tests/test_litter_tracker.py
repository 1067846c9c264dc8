"""The litter tracker (mission.litter_tracker) on the simulator's own drift (mission.sim.litter): a
current, the downwash of robots passing by, frames where the piece is hidden or out of view, several
pieces, clutter. Errors in metres against the simulated truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mission.litter_tracker import LitterObservation, LitterPrior, LitterTrack, LitterTracker, LitterTrackerSettings
from mission.sim.litter import Litter
from mission.sim.settings import CaptureSettings, DownwashSettings, LitterSettings
from planner.declare import read_settings
from planner.validate import InputError, Section

DT = 1.0 / 30.0        # camera frames
SIGMA_OBS = 0.03       # m, a detection's 1-σ per axis


def drifting(start, current, robots=None):
    """A simulated floating piece (the simulator's model: relaxation towards current + downwash)."""
    piece = Litter(np.array([*start, 0.0]), LitterSettings(), DownwashSettings(), CaptureSettings(),
                   np.array([*current, 0.0]), hook_length=0.3)
    piece.state.velocity = np.array([*current, 0.0])      # already drifting with the current
    return piece


def run(pieces, tracker, seconds, visible=lambda k, t: True, rng=None, robots=lambda t: np.array([[50.0, 50.0, 2.0]]),
        clutter=0.0, t_start=0.0):
    """Step the truth and feed the tracker observations of the pieces visible at each frame; returns the
    per-frame (t, truths (K, 2), tracks) history."""
    rng = rng or np.random.default_rng(0)
    history = []
    t = t_start
    rope = np.array([[100.0, 100.0, 2.0], [101.0, 100.0, 2.0]])
    R = SIGMA_OBS ** 2 * np.eye(2)
    for _ in range(int(round(seconds / DT))):
        for p in pieces:
            p.step(t, DT, robots(t), np.zeros(3), rope)
        t += DT
        obs = [LitterObservation(t, p.state.position[:2] + rng.normal(0.0, SIGMA_OBS, 2), R)
               for k, p in enumerate(pieces) if visible(k, t)]
        if clutter and rng.uniform() < clutter:
            obs.append(LitterObservation(t, rng.uniform(-20, 20, 2), R, "clutter"))
        rng.shuffle(obs)
        tracker.update(obs, t)
        history.append((t, np.array([p.state.position[:2] for p in pieces]), tracker.confirmed))
    return history


def by_id(tracks, i) -> LitterTrack:
    (tr,) = [tr for tr in tracks if tr.id == i]
    return tr


def test_a_drifting_piece_found_from_a_prior_1_m_off_and_its_drift_learned():
    piece = drifting((0.0, 0.0), (0.3, 0.0))
    tracker = LitterTracker([((1.0, 0.6), 1.0)], t0=0.0)
    history = run([piece], tracker, 6.0)
    t, truth, tracks = history[-1]
    (tr,) = tracks
    assert tr.prior and tr.confirmed and tr.id == 1
    assert np.linalg.norm(tr.xy - truth[0]) < 0.03
    assert np.linalg.norm(tr.v - (0.3, 0.0)) < 0.05, tr.v
    # its prediction 3 s ahead lands where the simulated piece will be
    xy, cov = tr.predict(t + 3.0)
    future = drifting(truth[0], (0.3, 0.0))
    future.state.velocity = piece.state.velocity.copy()
    for _ in range(90):
        future.step(0.0, DT, np.array([[50.0, 50.0, 2.0]]), np.zeros(3), np.array([[100.0, 100, 2], [101, 100, 2]]))
    err = np.linalg.norm(xy - future.state.position[:2])
    assert err < 0.15, err
    assert err < 3.0 * math.sqrt(np.linalg.eigvalsh(cov)[-1])


def test_the_truth_stays_inside_the_covariance_it_reports():
    """Consistency: the simulated piece (downwash pushing it as a robot flies over) is inside the
    tracker's 99 % ellipse on at least 95 % of the frames, over 10 seeds."""
    inside = total = 0
    for seed in range(10):
        rng = np.random.default_rng(seed)
        piece = drifting((0.0, 0.0), (0.2, -0.1))
        # a robot passes over the piece at 2 m height: its downwash pushes it sideways for a while
        robots = lambda t: np.array([[-3.0 + 0.5 * t, 0.8, 2.0]])  # noqa: E731
        tracker = LitterTracker([((0.5, -0.5), 1.0)], t0=0.0)
        hist = run([piece], tracker, 12.0, rng=rng, robots=robots, visible=lambda k, t: int(t * 3) % 2 == 0)
        for _t, truth, tracks in hist[30:]:
            e = tracks[0].xy - truth[0]
            d2 = float(e @ np.linalg.solve(tracks[0].cov[:2, :2], e))
            inside += d2 <= 9.21
            total += 1
    assert inside / total >= 0.95, inside / total


def test_hidden_under_the_rope_for_2_s_the_track_coasts_and_picks_the_piece_up_again():
    piece = drifting((0.0, 0.0), (0.3, 0.1))
    tracker = LitterTracker([((0.0, 0.0), 0.5)], t0=0.0)
    hidden = lambda k, t: not (4.0 <= t < 6.0)  # noqa: E731
    hist = run([piece], tracker, 8.0, visible=hidden)
    # at the end of the occlusion the prediction is still on the piece
    t, truth, tracks = [h for h in hist if h[0] < 6.0][-1]
    (tr,) = tracks
    assert tr.n_updates == pytest.approx(4.0 / DT, abs=2)
    err = np.linalg.norm(tr.xy - truth[0])
    assert err < 0.2 and err < 3.0 * tr.sigma_xy, (err, tr.sigma_xy)
    assert tr.last_seen < 4.0 + 1e-9
    # ... and after it, the same track (no new one) is back on it
    t, truth, tracks = hist[-1]
    assert [tr.id for tr in tracks] == [1]
    assert np.linalg.norm(tracks[0].xy - truth[0]) < 0.03


def test_out_of_view_for_15_s_the_covariance_grows_and_the_piece_comes_back_to_its_track():
    piece = drifting((0.0, 0.0), (0.25, 0.0))
    tracker = LitterTracker([((0.5, 0.0), 1.0)], t0=0.0)
    out = lambda k, t: not (3.0 <= t < 18.0)  # noqa: E731
    hist = run([piece], tracker, 20.0, visible=out)
    sig = {round(t, 1): tr[0].sigma_xy for t, _, tr in hist}
    assert sig[3.0] < 0.03 < sig[10.0] < sig[17.9]
    t, truth, tracks = [h for h in hist if h[0] < 18.0][-1]
    err = np.linalg.norm(tracks[0].xy - truth[0])
    assert err < 3.0 * tracks[0].sigma_xy, (err, tracks[0].sigma_xy)
    t, truth, tracks = hist[-1]
    assert [tr.id for tr in tracks] == [1]
    assert np.linalg.norm(tracks[0].xy - truth[0]) < 0.03


def test_several_pieces_keep_their_tracks_while_passing_close_and_one_is_hidden():
    pieces = [drifting((0.0, 0.0), (0.3, 0.0)), drifting((2.0, 0.35), (0.0, 0.0)), drifting((-1.0, 2.0), (0.1, -0.2))]
    priors = [LitterPrior((0.4, -0.3), 0.6), LitterPrior((1.6, 0.5), 0.6), LitterPrior((-1.2, 2.4), 0.6)]
    tracker = LitterTracker(priors, t0=0.0)
    # piece 0 overtakes piece 1 (0.35 m beside it) at t ~ 7 s; piece 2 is hidden from 3 to 5 s
    vis = lambda k, t: not (k == 2 and 3.0 <= t < 5.0)  # noqa: E731
    hist = run(pieces, tracker, 12.0, visible=vis, rng=np.random.default_rng(3))
    for t, truth, tracks in hist[60:]:
        assert sorted(tr.id for tr in tracks) == [1, 2, 3]
        for k in range(3):
            assert np.linalg.norm(by_id(tracks, k + 1).xy - truth[k]) < 0.1, (t, k)


def test_clutter_starts_tentative_tracks_that_never_move_the_piece_and_are_dropped():
    piece = drifting((0.0, 0.0), (0.2, 0.0))
    tracker = LitterTracker([((0.3, 0.3), 1.0)], t0=0.0)
    spawned = set()
    seen = lambda: spawned.update(tr.id for tr in tracker.tracks if not tr.prior)  # noqa: E731
    for k in range(10):
        hist = run([piece], tracker, 1.0, clutter=0.3, rng=np.random.default_rng(7 + k), t_start=float(k))
        seen()
    assert len(spawned) >= 3                                   # clutter made tentative tracks ...
    t, truth, tracks = hist[-1]
    assert [tr.id for tr in tracks] == [1]                      # ... none confirmed ...
    assert all(t - tr.last_seen <= 1.0 + 1e-9 for tr in tracker.tracks if not tr.prior)   # ... old ones dropped
    assert np.linalg.norm(by_id(tracks, 1).xy - truth[0]) < 0.03


def test_a_piece_the_plan_did_not_know_gets_a_confirmed_track():
    pieces = [drifting((0.0, 0.0), (0.2, 0.0)), drifting((5.0, 5.0), (0.0, 0.2))]
    tracker = LitterTracker([((0.0, 0.0), 0.5)], t0=0.0)
    run(pieces, tracker, 3.0)
    truth = np.array([p.state.position[:2] for p in pieces])
    new = [tr for tr in tracker.tracks if not tr.prior]
    assert len(new) == 1 and new[0].confirmed
    assert np.linalg.norm(new[0].xy - truth[1]) < 0.03
    assert np.linalg.norm(new[0].v - (0.0, 0.2)) < 0.1


def test_without_observations_the_prior_drifts_with_the_prior_current_and_grows():
    s = LitterTrackerSettings(current=(0.3, 0.0), sigma_current=0.1)
    tracker = LitterTracker([((1.0, 2.0), 0.5)], s)
    (tr,) = tracker.predict(100.0)                    # t0 = the first time: the prior holds here
    assert tr.t == 100.0 and np.allclose(tr.xy, (1.0, 2.0))
    (tr,) = tracker.predict(110.0)
    assert np.allclose(tr.xy, (4.0, 2.0))
    assert tr.sigma_xy > math.hypot(0.5, 1.0) - 1e-9   # position σ² ≥ 0.5² + (10 s · 0.1 m/s)²
    xy, cov = tr.predict(120.0)
    assert np.allclose(xy, (7.0, 2.0)) and cov[0, 0] > tr.cov[0, 0]
    # a frame older than the tracker's time changes nothing
    assert tracker.update([LitterObservation(105.0, (9.0, 9.0), np.eye(2) * 1e-4)], 105.0)[0].n_updates == 0
    assert tracker.rejected_stale == 1


def test_track_record_round_trip():
    tracker = LitterTracker([((1.0, 2.0), 0.5)], t0=0.0)
    (tr,) = tracker.update([LitterObservation(0.5, (1.1, 2.1), np.diag([1e-3, 2e-3]))], 0.5)
    back = LitterTrack.from_json(tr.to_json())
    assert back.id == tr.id and back.n_updates == 1 and back.prior
    assert np.allclose(back.xy, tr.xy, atol=1e-4) and np.allclose(back.cov, tr.cov, rtol=1e-4)
    assert np.allclose(back.predict(2.0)[0], tr.predict(2.0)[0], atol=1e-4)


def test_bad_input_is_refused_naming_it():
    with pytest.raises(ValueError, match="positive definite"):
        LitterObservation(0.0, (0.0, 0.0), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        LitterObservation(0.0, (math.nan, 0.0), np.eye(2))
    with pytest.raises(ValueError, match="sigma_m"):
        LitterTracker([((0.0, 0.0), 0.0)])


def test_settings_are_declared_keys():
    s = read_settings(LitterTrackerSettings, Section({"q_accel": 0.05, "current": [0.3, 0.0]}, "litter.tracker"))
    assert s.q_accel == 0.05 and tuple(s.current) == (0.3, 0.0)
    with pytest.raises(InputError, match="gate"):
        read_settings(LitterTrackerSettings, Section({"gate": -1}, "litter.tracker"))
