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
