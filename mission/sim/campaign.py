"""Campaigns: many randomised fast-simulation flights per setting, in parallel, with the same results
for a seed whatever runs them.

    jobs = campaign_jobs(settings, runs=50, seed=1)             # (setting, run i, seed + i) for each
    results = run_jobs(context, jobs, workers=2)                # this machine's cores (processes)
    results = run_jobs(context, jobs, workers=2, backend="dask")              # Dask's local cluster
    results = run_jobs(context, jobs, backend="dask", scheduler="tcp://host:8786")   # a Dask cluster

A setting is what a sweep compares: the planner weight w, the shape servo, re-planning in flight.
Run i of every setting flies the same randomised world (seed + i: common random numbers, see
mission/sim/ablation.py `randomised`), so the settings differ only in what is compared.

Identical for a seed whatever K
    Each flight depends on its job alone: the world, the noise and the litter's placement come from
    ``numpy.random.default_rng`` seeded by the job's seed, in a fresh simulation object, and its plan
    is planned once, before any job runs, and handed to every worker. The results are put back in
    job order (setting, then run) whatever order the workers finish in. A worker runs one flight at
    a time in one thread (OMP_NUM_THREADS=1, so no BLAS thread pool reorders a sum).

Backends: ``process`` — a pool of K worker processes on this machine (multiprocessing, spawn); ``dask``
— Dask's distributed scheduler (the ``campaign`` extra: ``pip install 'litter-rope[campaign]'``): a
``LocalCluster`` of K single-threaded worker processes here, or an existing cluster's scheduler
address for campaigns bigger than one machine. The flights are plain functions of picklable data, so
any engine that maps a function over jobs runs them; none is home-made here.

The capture rate of a setting is reported with its Wilson score interval (95 %: z = 1.96),

    centre = (p + z²/2n) / (1 + z²/n),   half = z √(p(1-p)/n + z²/4n²) / (1 + z²/n),

which stays inside [0, 1] and keeps its coverage for small n and p near 0 or 1 (Wilson 1927; Brown,
Cai & DasGupta 2001 recommend it over the normal approximation).
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Optional, Sequence

import numpy as np

#: z of a two-sided 95 % interval
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Setting:
    """One configuration a sweep compares."""

    w: float
    servo: bool = True
    replan: bool = False

    def label(self) -> str:
        return f"w={self.w:g} servo {'on' if self.servo else 'off'} replan {'on' if self.replan else 'off'}"


@dataclass(frozen=True)
class Job:
    setting: Setting
    run: int
    seed: int


@dataclass(frozen=True)
class Context:
    """Everything a flight needs besides its job (sent once to each worker): the scenario, its plan
    per weight w, the sweep's base simulation settings and options (no callables)."""

    scenario: Any
    plans: dict                    # w -> planner.plan.Plan
    base: Any                      # mission.sim.settings.SimSettings
    options: Any                   # mission.sim.fast.FastOptions (progress None)
    camera: bool = False


def campaign_jobs(settings: Sequence[Setting], runs: int, seed: int) -> list[Job]:
    """The jobs of a sweep, in the order results are reported: setting by setting, run 0..runs-1."""
    return [Job(s, i, seed + i) for s in settings for i in range(runs)]


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval (low, high) of a proportion successes / n (module doc); (nan, nan) for n = 0."""
    if n <= 0:
        return math.nan, math.nan
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


# -- one flight -------------------------------------------------------------------------------------
def run_job(ctx: Context, job: Job):
    """Fly one randomised mission of the sweep (a pure function of `ctx` and `job`)."""
    from mission.sim.ablation import RunResult, randomised
    from mission.sim.fast import run_fast

    s = job.setting
    sc = dataclasses.replace(ctx.scenario, weights=dataclasses.replace(ctx.scenario.weights, w=float(s.w)))
    settings, offset = randomised(ctx.base, job.seed, pieces=len(sc.litter))
    opts = dataclasses.replace(ctx.options, camera=ctx.camera, servo=s.servo, replan=s.replan, progress=None)
    rec = run_fast(sc, ctx.plans[s.w], settings, opts, litter_offset=offset)
    hook = np.linalg.norm(rec["hook"] - rec["hook_ref"], axis=1)
    active = (rec["t"] >= 0) & (rec["t"] <= rec.meta["plan_duration"])
    rms = lambda x: float(np.sqrt(np.mean(x[active] ** 2))) if active.any() else None
    dpsi = np.degrees(np.angle(np.exp(1j * (rec["psi_true"] - rec["psi_ref"]))))
    reasons = tuple(e["reason"] for e in rec.events if e["what"] in ("abort", "hold", "pilot"))
    return RunResult(
        w=float(s.w), servo=s.servo, run=job.run, seed=job.seed, captured=bool(rec["captured"][-1] > 0.5),
        outcome=rec.meta["outcome"], captured_at=rec.meta.get("captured_at"),
        litter_offset=(float(offset[0, 0]), float(offset[0, 1])),
        hook_rms=rms(hook), d_rms=rms(rec["d_true"] - rec["d_ref"]), psi_rms_deg=rms(dpsi), reasons=reasons,
        replan=s.replan, caught=int(rec.meta.get("caught", 0)), pieces=int(rec.meta.get("pieces", 1)),
        amendments=len(rec.meta.get("amendments") or []), sim_time=float(rec.meta["sim_time"]),
        wall_time=float(rec.meta["wall_time"]))


_CTX: Optional[Context] = None


def _worker_init(ctx: Context) -> None:
    global _CTX
    _CTX = ctx


def _worker_run(job: Job):
    assert _CTX is not None, "worker not initialised"
    return run_job(_CTX, job)


# -- many flights -----------------------------------------------------------------------------------
def run_jobs(ctx: Context, jobs: Sequence[Job], workers: int = 1, backend: str = "process",
             scheduler: Optional[str] = None, progress: Optional[Callable[[int, int, str], None]] = None) -> list:
    """Every job's RunResult, in job order (module doc). `workers` K >= 1; `backend` process | dask;
    `scheduler`: a running Dask scheduler's address (backend dask; None: a LocalCluster of K workers)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    jobs = list(jobs)
    out: list = [None] * len(jobs)

    def done(i: int, result) -> None:
        out[i] = result
        if progress is not None:
            n = sum(r is not None for r in out)
            progress(n, len(jobs), f"{jobs[i].setting.label()} run {jobs[i].run + 1}")

    if backend == "dask":
        _run_dask(ctx, jobs, workers, scheduler, done)
    elif backend != "process":
        raise ValueError(f"backend must be process or dask, got {backend!r}")
    elif workers == 1:
        for i, job in enumerate(jobs):
            done(i, run_job(ctx, job))
    else:
        _run_pool(ctx, jobs, workers, done)
    return out


def _run_pool(ctx: Context, jobs: list, workers: int, done: Callable) -> None:
    import multiprocessing as mp

    previous = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"          # inherited by the spawned workers (before numpy loads)
    try:
        with mp.get_context("spawn").Pool(workers, initializer=_worker_init, initargs=(ctx,)) as pool:
            for i, result in pool.imap_unordered(_indexed, list(enumerate(jobs))):
                done(i, result)
    finally:
        if previous is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = previous


def _indexed(item: tuple[int, Job]):
    i, job = item
    return i, _worker_run(job)


def dask_available() -> bool:
    """True when the `campaign` extra (Dask's distributed scheduler) is installed."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def _run_dask(ctx: Context, jobs: list, workers: int, scheduler: Optional[str], done: Callable) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise RuntimeError("the dask backend needs the campaign extra: pip install 'litter-rope[campaign]' "
                           "(Dask's distributed scheduler)") from None
    cluster = None
    if scheduler is None:
        # loopback only, no dashboard: K single-threaded worker processes on this machine
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, env={"OMP_NUM_THREADS": "1"})
    try:
        with Client(cluster if cluster is not None else scheduler) as client:
            shared = client.scatter(ctx, broadcast=True)
            futures = {client.submit(run_job, shared, job, pure=False): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                done(futures[fut], fut.result())
    finally:
        if cluster is not None:
            cluster.close()


# -- the summary ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SettingSummary:
    setting: Setting
    runs: int
    successes: int
    low: float                      # Wilson 95 % interval of the capture rate
    high: float
    caught_mean: float              # pieces caught per run (several pieces)
    pieces: int

    @property
    def rate(self) -> float:
        return self.successes / self.runs if self.runs else math.nan


def summarize(results: Iterable) -> list[SettingSummary]:
    """One line per setting, in the order the settings first appear."""
    groups: dict[Setting, list] = {}
    for r in results:
        groups.setdefault(Setting(r.w, r.servo, r.replan), []).append(r)
    out = []
    for s, rs in groups.items():
        k = sum(r.success for r in rs)
        low, high = wilson(k, len(rs))
        out.append(SettingSummary(s, len(rs), k, low, high, float(np.mean([r.caught for r in rs])),
                                  max(r.pieces for r in rs)))
    return out


def write_figure(summaries: Sequence[SettingSummary], path, title: str = "") -> Any:
    """One figure per sweep: the capture rate of each setting with its Wilson 95 % interval."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 0.6 + 0.55 * len(summaries)))
    y = np.arange(len(summaries))[::-1]
    rates = np.array([100 * s.rate for s in summaries])
    lo = rates - np.array([100 * s.low for s in summaries])
    hi = np.array([100 * s.high for s in summaries]) - rates
    ax.barh(y, rates, color=["tab:green" if s.setting.replan else "tab:gray" for s in summaries], alpha=0.75)
    ax.errorbar(rates, y, xerr=[lo, hi], fmt="none", ecolor="k", capsize=4, lw=1.2)
    for yi, s in zip(y, summaries):
        ax.text(101, yi, f"{s.successes}/{s.runs}", va="center", fontsize=9)
    ax.set_yticks(y, [s.setting.label() for s in summaries])
    ax.set_xlim(0, 112)
    ax.set_xlabel("capture rate [%] (bars: Wilson 95 % interval)")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["Setting", "Job", "Context", "campaign_jobs", "run_job", "run_jobs", "wilson", "summarize",
           "SettingSummary", "write_figure", "dask_available", "Z95"]
