"""Wind (steady + gusts) and GPS errors: seeded random processes, stepped by the simulator.

Gusts and the correlated part of the GPS error are first-order Gauss-Markov processes
(Ornstein-Uhlenbeck), each axis independent, discretised exactly for a step Δt:

    x_{k+1} = φ x_k + σ √(1 - φ²) ξ_k,     φ = exp(-Δt / τ),  ξ_k ~ N(0, I)

so the stationary standard deviation is σ and the autocorrelation is exp(-|lag| / τ) whatever Δt is.

Wind acts on a vehicle as linear aerodynamic drag in the world frame W:

    F_wind = c_d (w(t) - v)       [N], with c_d [N/(m/s)], w the air velocity, v the vehicle's velocity.

A GPS position measurement of robot i (world frame, m) is

    p_meas = p_true + b_i + n_i(t)

with b_i a constant bias (fixed in the scenario, or drawn once per run from N(0, σ_b²) per horizontal
axis — plain GPS; zero for RTK) and n_i a Gauss-Markov process of std σ_n and correlation time τ_n.
The vertical axis gets half the horizontal std, bias and noise alike (GNSS vertical errors are larger
in reality, but PX4 fuses the barometer for height, which this model lumps into the same process).
"""
from __future__ import annotations

import numpy as np

from mission.sim.settings import GpsSettings, WindSettings


class GaussMarkov:
    """A vector Gauss-Markov process of stationary std `std` and correlation time `tau` [s]."""

    def __init__(self, std: float | np.ndarray, tau: float, rng: np.random.Generator, dim: int = 3):
        self.std = np.broadcast_to(np.asarray(std, float), (dim,)).copy()
        self.tau = float(tau)
        self.rng = rng
        # Start in the stationary distribution, so the statistics do not depend on the start time.
        self.value = self.std * rng.standard_normal(dim)

    def step(self, dt: float) -> np.ndarray:
        phi = np.exp(-dt / self.tau)
        self.value = phi * self.value + self.std * np.sqrt(1.0 - phi * phi) * self.rng.standard_normal(self.value.shape)
        return self.value


class Wind:
    """Air velocity w(t) [m/s, W] = steady + gusts; the same air mass acts on both vehicles."""

    def __init__(self, settings: WindSettings, rng: np.random.Generator):
        self.settings = settings
        self.steady = np.asarray(settings.velocity, float)
        # Vertical gusts are weaker near the surface: half the horizontal std.
        std = settings.gust_std * np.array([1.0, 1.0, 0.5])
        self.gust = GaussMarkov(std, settings.gust_time_constant, rng)

    def step(self, dt: float) -> np.ndarray:
        self.gust.step(dt)
        return self.velocity

    @property
    def velocity(self) -> np.ndarray:
        return self.steady + self.gust.value

    def force(self, vehicle_velocity: np.ndarray) -> np.ndarray:
        """Drag force [N, W] on a vehicle moving at `vehicle_velocity` [m/s, W]."""
        return self.settings.drag * (self.velocity - np.asarray(vehicle_velocity, float))


class Gps:
    """One robot's GPS position error process (world frame)."""

    def __init__(self, settings: GpsSettings, rng: np.random.Generator):
        self.settings = settings
        if settings.bias is not None:
            self.bias = np.asarray(settings.bias, float).copy()
        else:
            self.bias = settings.bias_std * rng.standard_normal(3) * np.array([1.0, 1.0, 0.5])
        self.noise = GaussMarkov(settings.noise_std * np.array([1.0, 1.0, 0.5]), settings.time_constant, rng)

    def step(self, dt: float) -> None:
        self.noise.step(dt)

    @property
    def error(self) -> np.ndarray:
        return self.bias + self.noise.value

    def measure(self, p_true: np.ndarray) -> np.ndarray:
        """The position [m, W] the robot believes it is at."""
        return np.asarray(p_true, float) + self.error


class Current:
    """The water's surface velocity c(p, t) [m/s, W]: a river's flow with a profile across the channel,
    plus eddies (a Gauss-Markov process shared by the whole surface).

    The channel runs along the unit vector e = velocity / |velocity| through the point `centerline`; a
    point p is n = e⊥ · (p - centerline) across it (e⊥ = e turned +90° about z). The along-channel speed
    is, with c0 = |velocity| the speed on the centreline and W the channel's width:

        uniform     c(n) = c0
        parabolic   c(n) = c0 · max(0, 1 - (2 n / W)²)      (no-slip at the banks, fastest mid-channel)
        linear      c(n) = c0 · clip(1 + 2 n / W, 0, 2)      (a shear: c0 mid-channel, 0 and 2 c0 at the banks)

    and the velocity is c(n) e + eddy(t).
    """

    def __init__(self, settings, rng: np.random.Generator | None = None):
        self.settings = settings
        v = np.asarray(settings.velocity, float)
        self.v0 = np.array([v[0], v[1], 0.0])
        c0 = float(np.hypot(v[0], v[1]))
        self.c0 = c0
        self.e = self.v0 / c0 if c0 > 0 else np.array([1.0, 0.0, 0.0])
        self.e_perp = np.array([-self.e[1], self.e[0], 0.0])
        self.centerline = np.array([settings.centerline[0], settings.centerline[1], 0.0], float)
        self.eddy = (GaussMarkov(settings.eddy_std * np.array([1.0, 1.0, 0.0]), settings.eddy_time_constant,
                                 rng if rng is not None else np.random.default_rng(0))
                     if settings.eddy_std > 0 else None)

    @property
    def uniform(self) -> bool:
        return self.settings.profile == "uniform" and self.eddy is None

    def step(self, dt: float) -> None:
        if self.eddy is not None:
            self.eddy.step(dt)

    def speed_across(self, n: float | np.ndarray) -> np.ndarray:
        """c(n) [m/s] along the channel at n [m] across it (see the class doc)."""
        n = np.asarray(n, float)
        half = 0.5 * float(self.settings.width)
        if self.settings.profile == "parabolic":
            return self.c0 * np.maximum(0.0, 1.0 - (n / half) ** 2)
        if self.settings.profile == "linear":
            return self.c0 * np.clip(1.0 + n / half, 0.0, 2.0)
        return self.c0 * np.ones_like(n)

    def velocity(self, p: np.ndarray) -> np.ndarray:
        """c(p, t) [m/s, W] at the surface point p (x, y used); z = 0."""
        if self.settings.profile == "uniform":
            out = self.v0.copy()
        else:
            n = float(self.e_perp @ (np.array([p[0], p[1], 0.0]) - self.centerline))
            out = float(self.speed_across(n)) * self.e
        if self.eddy is not None:
            out = out + self.eddy.value
        return out
