"""The coupled world: PX4 vehicles holding the rope, with wind and GPS errors (no planner, no link)."""
import math

import numpy as np
import pytest

from mission.sim.dynamics import GRAVITY, Setpoint
from mission.sim.settings import parse_simulation
from mission.sim.world import World, world_to_ned
from planner.catenary import Catenary

L, M_ROPE, M_ROBOT, Z_ATT = 2.8, 0.25, 2.0, 0.12


def _world(sim: dict, y_half: float = 1.0) -> World:
    s = parse_simulation(sim)
    starts = {"robot1": np.array([0.0, y_half, 0.0]), "robot2": np.array([0.0, -y_half, 0.0])}
    w = World(s, starts, np.array([20.0, 0.0, 0.0]), L, M_ROPE, 0.30, Z_ATT, M_ROBOT, np.random.default_rng(s.seed))
    for veh in w.vehicles.values():
        assert veh.pilot_takeoff(2.0).accepted
    return w


def _offboard(w: World, targets: dict, seconds: float) -> None:
    """Climb, then fly both vehicles to fixed world positions in OFFBOARD for `seconds` (PX4 enters
    OFFBOARD only after more than a second of setpoints: they stream from the start of the climb's
    last 1.2 s)."""
    for k in range(int(3.0 * 50)):
        if k >= int(1.8 * 50):
            for robot, p in targets.items():
                w.vehicles[robot].offboard_setpoint(Setpoint(position=world_to_ned(p), velocity=np.zeros(3), yaw=0.0))
        w.step(0.02)
    for _ in range(int(seconds * 50)):
        for robot, p in targets.items():
            w.vehicles[robot].offboard_setpoint(Setpoint(position=world_to_ned(p), velocity=np.zeros(3), yaw=0.0))
            if w.vehicles[robot].mode != "OFFBOARD":
                assert w.vehicles[robot].set_mode("OFFBOARD").accepted
        w.step(0.02)


QUIET = {"robot1": {"noise_std": 0.0}, "robot2": {"noise_std": 0.0}}


def test_hovering_robots_roll_to_hold_the_rope_as_statics_predicts():
    w = _world({"gps": QUIET})
    for _ in range(int(8.0 * 50)):
        w.step(0.02)
    a1, a2 = w.attachment("robot1"), w.attachment("robot2")
    cat = Catenary.between(a1, a2, L, M_ROPE)
    f1, _ = cat.end_forces()
    # Thrust balances weight + rope pull: tan(roll) = horizontal pull / (M g + downward pull).
    expected = math.atan2(math.hypot(f1[0], f1[1]), M_ROBOT * GRAVITY - f1[2])
    assert abs(w.roll("robot1")) == pytest.approx(expected, rel=0.03)
    assert abs(w.roll("robot1")) > math.radians(1.0)
    # Robot 1 (at +y) is pulled towards -y by the rope: its thrust leans away from robot 2, to +y,
    # and its attachment point (below the centre of mass along the body axis) swings towards the rope.
    assert w.body_up("robot1")[1] > 0 > w.body_up("robot2")[1]
    assert w.body_up("robot1")[2] > 0.99
    assert w.attachment("robot1")[2] < w.position("robot1")[2] - 0.11
    assert w.rope.tension[0] == pytest.approx(np.linalg.norm(f1), rel=1e-6)


@pytest.mark.slow
def test_vehicles_fly_their_gps_estimate_so_a_bias_moves_the_true_vehicle():
    bias = [0.4, -0.3, 0.0]
    w = _world({"gps": {"robot1": {"noise_std": 0.0}, "robot2": {"noise_std": 0.0, "bias": bias}}})
    target = np.array([0.0, -1.1, 2.0])
    _offboard(w, {"robot1": np.array([0.0, 1.1, 2.0]), "robot2": target}, 10.0)
    # The estimate is flown onto the setpoint (integrator against the rope), the truth is off by -bias.
    np.testing.assert_allclose(w.estimated_position("robot2"), target, atol=0.03)
    np.testing.assert_allclose(w.position("robot2") - w.estimated_position("robot2"), -np.array(bias), atol=1e-9)


@pytest.mark.slow
def test_a_taut_rope_does_not_blow_up_the_simulation():
    # Hovering 3.4 m apart with a 2.8 m rope: the rope is stretched, forces are bounded (below what
    # the vehicles can hold: 2 kg x 5 m/s²), nothing diverges.
    w = _world({"rope": {"max_force": 8.0}, "gps": QUIET}, y_half=1.7)
    # Setpoints far beyond the rope's reach: the position loop pulls with ~9 N, more than F_max.
    _offboard(w, {"robot1": np.array([0.0, 4.0, 2.0]), "robot2": np.array([0.0, -4.0, 2.0])}, 4.0)
    peak = 0.0
    for _ in range(int(4.0 * 50)):
        for robot, y in (("robot1", 4.0), ("robot2", -4.0)):
            w.vehicles[robot].offboard_setpoint(Setpoint(position=world_to_ned([0, y, 2.0]), velocity=np.zeros(3), yaw=0.0))
        w.step(0.02)
        peak = max(peak, *w.rope.tension)
        assert np.all(np.isfinite(w.position("robot1")))
    assert w.rope.taut and w.rope.bounded and peak <= 8.0 + 1e-9
    assert w.rope.stretch > 0 and w.separation > L   # overpowered: reported as stretch, not a crash
