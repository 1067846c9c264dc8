"""The flight summary against values computed by hand from a made-up recording."""
import math

import numpy as np
import pytest

from mission.sim.recording import Recorder
from mission.sim.report import summarize, write_figures


def _recording(n=101):
    rec = Recorder({"scenario": "made-up", "plan_duration": 10.0, "captured_at": 6.0})
    for k in range(n):
        t = k * 0.1
        hook_ref = np.array([0.5 * t, 0.0, 0.0])
        err = 0.1 if k % 2 else 0.3                          # alternating hook error along z
        a_ref, d_ref, psi_ref = 5.0, 1.0, 0.2
        rec.add(t=t, p1=hook_ref + [0, 0.5, 1.3], p2=hook_ref + [0, -0.5 - 0.01 * k, 1.3],
                p1_plan=hook_ref + [0, 0.5, 1.3], p2_plan=hook_ref + [0, -0.5, 1.3],
                p1_cmd=hook_ref + [0, 0.5, 1.3], p2_cmd=hook_ref + [0, -0.5, 1.3],
                dp1=[0.0, 0.02 * (k % 3), 0.0], dp2=[0.0, -0.02 * (k % 3), 0.0],
                hook=hook_ref + [0, 0, err], hook_ref=hook_ref,
                a_ref=a_ref, b_ref=a_ref * d_ref, psi_ref=psi_ref, d_ref=d_ref,
                a_true=a_ref + 0.5, b_true=a_ref * d_ref, psi_true=psi_ref + math.radians(2.0), d_true=d_ref - 0.05,
                a_est=math.nan if k < 50 else a_ref, b_est=math.nan if k < 50 else a_ref * d_ref,
                psi_est=math.nan if k < 50 else psi_ref + math.radians(2.0),
                est_a1=hook_ref + [0, 0.5, 1.18], tension1=1.2 + 0.001 * k, tension2=1.3,
                roll1=math.radians(-3.0), roll2=math.radians(1.0) if k != 40 else math.radians(4.0),
                separation=1.0 + 0.01 * k, litter=[3.0, 0.0, 0.0], captured=float(t >= 6.0),
                rope=np.zeros((5, 3)), gps_err1=np.zeros(3), gps_err2=np.zeros(3))
    rec.event(4.0, "robot2", "abort", "peer_silent: made up")
    return rec.finish()


def test_summary_figures_match_hand_computation():
    s = summarize(_recording())
    # hook error alternates 0.3 (even k) / 0.1 (odd k): 51 and 50 samples over t in [0, 10]
    rms = math.sqrt((51 * 0.09 + 50 * 0.01) / 101)
    assert s["hook_tracking"]["rms"] == pytest.approx(rms, abs=2e-6)  # summary.json rounds to 1e-6
    assert s["hook_tracking"]["max"] == pytest.approx(0.3)
    assert s["shape_error"]["a_rms"] == pytest.approx(0.5)
    assert s["shape_error"]["d_rms"] == pytest.approx(0.05)
    assert s["shape_error"]["psi_rms_deg"] == pytest.approx(2.0, abs=2e-6)  # summary.json rounds to 1e-6
    assert s["estimate_error"]["frames_with_estimate"] == 51
    # the estimate (a_ref from k = 50) against the true rope (a_ref + 0.5): 0.5 1/m, 0.5 / 5.5 of the mean a
    assert s["estimate_error"]["a_rms"] == pytest.approx(0.5)
    assert s["estimate_error"]["a_mean"] == pytest.approx(5.5)
    assert s["estimate_error"]["a_rel_rms"] == pytest.approx(0.5 / 5.5, abs=2e-6)
    assert s["estimate_error"]["psi_rms_deg"] == pytest.approx(0.0, abs=2e-6)
    assert s["correction"]["max"] == pytest.approx(0.04)
    assert s["min_separation"] == pytest.approx(1.0)
    assert s["max_roll_deg"] == pytest.approx(4.0)
    assert s["tension"]["max"] == pytest.approx(1.3)
    assert s["captured"] is True and s["captured_at"] == 6.0
    assert s["aborts"] == [{"t": 4.0, "robot": "robot2", "reason": "peer_silent: made up"}]


@pytest.mark.slow
def test_figures_are_written_for_a_recording(tmp_path):
    paths = write_figures(_recording(), tmp_path)
    assert sorted(p.name for p in paths) == ["hook.png", "shape.png", "trajectories_3d.png", "trajectories_top.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
