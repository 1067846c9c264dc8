"""Shape servo in pure closed loop on the exact rope model: decay rate achieved vs designed, settling,
GPS-bias rejection, and the cost of one `ShapeServo.update` call. Saves out/servo_closed_loop.png.

    OMP_NUM_THREADS=1 .venv/bin/python bench/servo_closed_loop.py

The loop: the robots fly planned + Δp; the true attachment points start 0.3 m wider and 10° off in
yaw (about the midpoint) from the plan; the camera sees the true shape at 15 Hz (model s(r) of
mission/servo_model.py, no noise).
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.servo import ServoSettings, ShapeSample as Estimate, ShapeServo  # noqa: E402
from mission.servo_model import shape_from_attachments  # noqa: E402
from planner.frames import tool_y_axis  # noqa: E402

L = 2.8
RATE_HZ = 15.0
DT = 1.0 / RATE_HZ
D_REF, PSI_REF = 1.3, 0.4
HOOK = np.array([1.0, 2.0, 3.0])
OUT = Path(__file__).resolve().parents[1] / "out" / "servo_closed_loop.png"


def pair(d: float, psi: float) -> tuple[np.ndarray, np.ndarray]:
    return HOOK + d / 2 * tool_y_axis(psi), HOOK - d / 2 * tool_y_axis(psi)


S_REF = np.array(shape_from_attachments(*pair(D_REF, PSI_REF), L))
SCALE = np.array([S_REF[0], S_REF[1], math.radians(10.0)])  # makes the components comparable


def run(settings: ServoSettings, a1: np.ndarray, a2: np.ndarray, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    servo = ShapeServo(settings, L)
    dp1 = dp2 = np.zeros(3)
    t_all, errors = [], []
    for n in range(int(seconds * RATE_HZ)):
        t = n * DT
        out = servo.update(t, Estimate(t, *shape_from_attachments(a1 + dp1, a2 + dp2, L)), S_REF, True)
        dp1, dp2 = out.dp1, out.dp2
        t_all.append(t)
        errors.append(out.error / SCALE)
    return np.array(t_all), np.array(errors)


def fitted_rate(t: np.ndarray, errors: np.ndarray) -> float:
    nrm = np.linalg.norm(errors, axis=1)
    sel = (nrm < nrm[0] / 3) & (nrm > 1e-3 * nrm[0])
    return float(-np.polyfit(t[sel], np.log(nrm[sel]), 1)[0])


def settling_time(t: np.ndarray, errors: np.ndarray, fraction: float) -> float:
    nrm = np.linalg.norm(errors, axis=1)
    above = np.nonzero(nrm > fraction * nrm[0])[0]
    return float(t[above[-1] + 1]) if above[-1] + 1 < len(t) else math.inf


def main() -> int:
    a1, a2 = pair(D_REF + 0.3, PSI_REF + math.radians(10.0))
    p_only = ServoSettings(k_i=0.0)
    pi = ServoSettings()
    t, e_p = run(p_only, a1, a2, 20.0)
    _, e_pi = run(pi, a1, a2, 20.0)
    designed = -math.log(1.0 - p_only.k_c * DT) / DT
    print(f"wrong start: separation +0.3 m, yaw +10 deg, d_ref = {D_REF} m, camera {RATE_HZ:g} Hz")
    print(f"  P  (k_c={p_only.k_c}): decay rate {fitted_rate(t, e_p):.4f} 1/s, designed k_c = {p_only.k_c} "
          f"(discrete {designed:.4f}); 1% in {settling_time(t, e_p, 0.01):.2f} s")
    print(f"  PI (k_c={pi.k_c}, k_i={pi.k_i}, n_w={pi.window}): tail rate {fitted_rate(t, e_pi):.4f} 1/s; "
          f"1% in {settling_time(t, e_pi, 0.01):.2f} s, 0.1% in {settling_time(t, e_pi, 0.001):.2f} s")

    bias = 0.2 * np.array([0.6, -0.48, 0.64])
    b1, b2 = pair(D_REF, PSI_REF)
    _, e_open = run(ServoSettings(enabled=False), b1, b2 - bias, 10.0)
    _, e_closed = run(pi, b1, b2 - bias, 10.0)
    print(f"GPS bias 0.2 m on robot 2: scaled shape error open loop {np.linalg.norm(e_open[-1]):.4f}, "
          f"servo after 10 s {np.linalg.norm(e_closed[-1]):.2e}")

    servo = ShapeServo(pi, L)
    shape = shape_from_attachments(a1, a2, L)
    costs = []
    for n in range(2000):
        est = Estimate(n * DT, *shape)
        t0 = time.perf_counter()
        servo.update(n * DT, est, S_REF, True)
        costs.append(time.perf_counter() - t0)
    costs_us = np.array(costs[100:]) * 1e6
    print(f"ShapeServo.update: median {np.median(costs_us):.0f} us, p95 {np.percentile(costs_us, 95):.0f} us "
          f"(this machine, one core)")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    labels = ["a / a_ref", "b / b_ref", "psi / 10 deg"]
    for ax, errors, title in ((axes[0], e_p, "P only"), (axes[1], e_pi, "PI (defaults)")):
        for i, label in enumerate(labels):
            ax.semilogy(t, np.abs(errors[:, i]) + 1e-12, label=f"|e| {label}")
        ax.semilogy(t, np.linalg.norm(errors, axis=1), "k", lw=2, label="|e| scaled")
        ax.semilogy(t, np.linalg.norm(errors[0]) * np.exp(-p_only.k_c * t), "k--", label="designed exp(-k_c t)")
        ax.set_title(title)
        ax.set_xlabel("t [s]")
        ax.set_ylim(1e-7, 3)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("shape error (scaled)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Shape servo from a wrong start (separation +0.3 m, yaw +10°)")
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110)
    plt.close(fig)
    print(f"figure: {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
