"""The ablation study (the paper's table): N randomised flights per planner weight w (and servo on/off).

Each configuration (w, servo) flies the same N randomised worlds (common random numbers: run i uses
the seed ``seed + i`` for every configuration, so the configurations differ only in what is compared).
Per run the randomisation draws, from that seed:

- the litter's true position: uniform in a disc of radius ``simulation.litter.randomize_radius``
  (default for sweeps: 0.25 m) around the scenario's position (the planner keeps the nominal one);
- the steady wind's direction: uniform, at the scenario's speed; the gusts;
- the GPS noise processes (and the biases of receivers of kind ``gps``), camera/estimate noise.

A run succeeds when the litter is caught (and no robot aborted). The table counts successes and
failures and the success rate per configuration, as in the paper (water channel, w = 1.0: 4/6,
w = 0: 1/6), and the mean RMS errors over the plan of the hook (|hook - p_hook|), the separation d
and the rope yaw ψ (true rope against the plan) — what the shape servo buys shows in d and ψ.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

import numpy as np

from mission.sim.fast import FastOptions
from mission.sim.settings import SimSettings, parse_simulation

#: litter displacement radius [m] used by sweeps when the scenario sets none
DEFAULT_LITTER_RADIUS = 0.25


@dataclass(frozen=True)
class RunResult:
    w: float
    servo: bool
    run: int
    seed: int
    captured: bool
    outcome: str
    captured_at: Optional[float]
    litter_offset: tuple[float, float]
    hook_rms: Optional[float]
    d_rms: Optional[float] = None              # true separation vs plan [m]
    psi_rms_deg: Optional[float] = None        # true rope yaw vs plan [deg]
    reasons: tuple[str, ...] = ()
    replan: bool = False                       # re-planning in flight (mission.sim.fast_replan)
    caught: int = 0                            # pieces caught
    pieces: int = 1                            # pieces in the water
    amendments: int = 0                        # amendments sent
    sim_time: float = 0.0                      # s simulated
    wall_time: float = dataclasses.field(default=0.0, compare=False)   # s it took (the machine's, not the run's)

    @property
    def success(self) -> bool:
        return self.outcome == "captured"


@dataclass(frozen=True)
class Row:
    w: float
    servo: bool
    runs: int
    successes: int
    hook_rms: float = math.nan                 # mean over the runs [m]
    d_rms: float = math.nan                    # [m]
    psi_rms_deg: float = math.nan              # [deg]
    replan: bool = False
    ci_low: float = math.nan                   # Wilson 95 % interval of the success rate
    ci_high: float = math.nan
    caught_mean: float = math.nan              # pieces caught per run
    pieces: int = 1

    @property
    def failures(self) -> int:
        return self.runs - self.successes

    @property
    def rate(self) -> float:
        return self.successes / self.runs if self.runs else math.nan


def parse_sweep(text: str) -> tuple[str, list[float]]:
    """``w=0,1.0,1.5`` -> ("w", [0.0, 1.0, 1.5]); only the planner weight w can be swept."""
    from planner.validate import InputError

    name, sep, values = text.partition("=")
    if not sep or name.strip() != "w":
        raise InputError(f"must be w=V1,V2,... (the planner weight), got {text!r}", "--sweep")
    out = []
    for v in values.split(","):
        try:
            x = float(v)
        except ValueError:
            raise InputError(f"{v!r} is not a number", "--sweep") from None
        if not (math.isfinite(x) and x >= 0):
            raise InputError(f"weights must be finite and >= 0, got {v!r}", "--sweep")
        out.append(x)
    if not out:
        raise InputError("needs at least one value", "--sweep")
    return "w", out


def parse_servo(text: str, flag: str = "--servo") -> list[bool]:
    """``on,off`` -> [True, False] (`flag` names the option in errors)."""
    from planner.validate import InputError

    out = []
    for v in text.split(","):
        v = v.strip().lower()
        if v not in ("on", "off"):
            raise InputError(f"values must be on or off, got {v!r}", flag)
        out.append(v == "on")
    return out


def randomised(settings: SimSettings, seed: int, pieces: int = 1) -> tuple[SimSettings, np.ndarray]:
    """The settings of one randomised run and each piece's displacement (pieces, 3) [m, W] (module doc)."""
    rng = np.random.default_rng([seed, 0xAB1A7])
    radius = settings.litter.sweep_radius
    if radius is None:
        radius = settings.litter.randomize_radius or DEFAULT_LITTER_RADIUS
    offset = np.zeros((pieces, 3))
    for k in range(pieces):
        r, ang = radius * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
        offset[k, :2] = r * math.cos(ang), r * math.sin(ang)
    w = settings.wind
    speed = float(np.hypot(*w.velocity[:2]))
    heading = rng.uniform(0.0, 2.0 * math.pi)
    wind = dataclasses.replace(w, velocity=np.array([speed * math.cos(heading), speed * math.sin(heading),
                                                     float(w.velocity[2])]))
    litter = dataclasses.replace(settings.litter, randomize_radius=0.0)
    return settings.with_(seed=int(seed), wind=wind, litter=litter), offset


def run_ablation(scenario: Any, plan_for: Callable[[Any], Any], weights: Sequence[float], servo: Sequence[bool],
                 runs: int, seed: int, camera: bool = False,
                 progress: Optional[Callable[[int, int, str], None]] = None,
                 base_options: FastOptions | None = None, replan: Sequence[bool] = (False,), workers: int = 1,
                 backend: str = "process", scheduler: Optional[str] = None) -> list[RunResult]:
    """Fly `runs` randomised missions for every (w, servo, replan); `plan_for(scenario)` plans one
    scenario. `workers`, `backend`, `scheduler`: how (mission.sim.campaign.run_jobs); the results are
    the same whatever they are."""
    from mission.sim.campaign import Context, Setting, campaign_jobs, run_jobs

    base = parse_simulation(scenario.simulation, scenario.source)
    plans = {float(w): plan_for(dataclasses.replace(scenario, weights=dataclasses.replace(scenario.weights, w=float(w))))
             for w in weights}
    # a sweep keeps only the outcome and the RMS errors of each flight: 5 samples a second are plenty
    options = dataclasses.replace(base_options or FastOptions(), progress=None, record_rate_hz=5.0)
    ctx = Context(scenario, plans, base, options, camera)
    settings = [Setting(float(w), bool(srv), bool(rp)) for w in weights for srv in servo for rp in replan]
    return run_jobs(ctx, campaign_jobs(settings, runs, seed), workers, backend, scheduler, progress)


def table(results: Sequence[RunResult]) -> list[Row]:
    """One row per (w, servo, replan), in the order they first appear."""
    from mission.sim.campaign import wilson

    rows: dict[tuple[float, bool, bool], list[RunResult]] = {}
    for r in results:
        rows.setdefault((r.w, r.servo, r.replan), []).append(r)

    def mean(values):
        v = [x for x in values if x is not None and math.isfinite(x)]
        return float(np.mean(v)) if v else math.nan

    out = []
    for (w, s, rp), rs in rows.items():
        k = sum(r.success for r in rs)
        low, high = wilson(k, len(rs))
        out.append(Row(w, s, len(rs), k, mean(r.hook_rms for r in rs), mean(r.d_rms for r in rs),
                       mean(r.psi_rms_deg for r in rs), rp, low, high, mean(r.caught for r in rs),
                       max(r.pieces for r in rs)))
    return out


def format_table(rows: Sequence[Row], show_servo: bool = True, show_replan: bool = False) -> str:
    """The summary table: successes, failures, the success rate with its Wilson 95 % interval, the
    pieces caught per run (several pieces), and the mean RMS errors."""
    several = any(r.pieces > 1 for r in rows)
    head = (["w"] + (["servo"] if show_servo else []) + (["replan"] if show_replan else [])
            + ["runs", "successes", "failures", "success rate", "95 % CI"]
            + (["caught/run"] if several else []) + ["hook rms", "d rms", "psi rms"])
    body = []
    for r in rows:
        cells = ([f"{r.w:g}"] + (["on" if r.servo else "off"] if show_servo else [])
                 + (["on" if r.replan else "off"] if show_replan else [])
                 + [str(r.runs), str(r.successes), str(r.failures), f"{100 * r.rate:.1f} %",
                    f"{100 * r.ci_low:.0f}-{100 * r.ci_high:.0f} %"]
                 + ([f"{r.caught_mean:.2f} of {r.pieces}"] if several else [])
                 + [f"{r.hook_rms:.3f} m", f"{r.d_rms:.3f} m", f"{r.psi_rms_deg:.1f} deg"])
        body.append(cells)
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.rjust(wd) for c, wd in zip(cells, widths))
    return "\n".join([line(head), line(["-" * wd for wd in widths])] + [line(b) for b in body])


def to_json(results: Sequence[RunResult], rows: Sequence[Row]) -> dict:
    return {
        "table": [{"w": r.w, "servo": r.servo, "replan": r.replan, "runs": r.runs, "successes": r.successes,
                   "failures": r.failures, "success_rate": r.rate, "ci95": [r.ci_low, r.ci_high],
                   "caught_mean": r.caught_mean, "pieces": r.pieces, "hook_rms": r.hook_rms, "d_rms": r.d_rms,
                   "psi_rms_deg": r.psi_rms_deg}
                  for r in rows],
        "runs": [dataclasses.asdict(r) for r in results],
    }
