"""External forces on real-time mock vehicles: the hook the simulation uses to couple them through the rope."""
import socket
import time

import numpy as np
import pytest

from mission.ports import free_port
from mission.sim.autopilot import MockAutopilot
from mission.sim.dynamics import GRAVITY, VehicleParams
from tests.fixtures.autopilot import distinct_home

pytestmark = [pytest.mark.slow, pytest.mark.timeout(30)]


def test_two_vehicles_reading_each_other_in_their_force_providers():
    """Each provider reads the OTHER vehicle's true state (as a rope would) — no deadlock — and the
    force acts: a disarmed vehicle in the air held up by exactly its weight does not fall."""
    params = VehicleParams(drag_coeff=0.0)
    a = MockAutopilot(free_port(socket.SOCK_DGRAM), distinct_home(0), position_ned=(0.0, 0.0, -5.0), vehicle_params=params)
    b = MockAutopilot(free_port(socket.SOCK_DGRAM), distinct_home(1), position_ned=(0.0, 0.0, -5.0), vehicle_params=params)
    calls = {"a": 0, "b": 0}

    def holding(me, other, key):
        def provider(state):
            calls[key] += 1
            other.true_state()  # takes the other vehicle's lock from this vehicle's thread
            return np.array([0.0, 0.0, -params.mass_kg * GRAVITY])  # up, N (NED)
        return provider

    a.set_external_force_provider(holding(a, b, "a"))
    b.set_external_force_provider(holding(b, a, "b"))
    with a, b:
        time.sleep(1.0)
        assert calls["a"] > 20 and calls["b"] > 20
        for ap in (a, b):
            assert not ap.armed
            assert ap.true_position_ned()[2] == pytest.approx(-5.0, abs=1e-9)
        # remove the force: it falls (free fall, no drag)
        a.set_external_force_provider(None)
        time.sleep(0.5)
        assert a.true_position_ned()[2] > -5.0 + 0.5
        assert b.true_position_ned()[2] == pytest.approx(-5.0, abs=1e-9)


def test_a_failing_provider_stops_the_vehicle_and_is_reported(mock_vehicle_factory):
    ap = mock_vehicle_factory()

    def broken(state):
        raise ZeroDivisionError("rope model bug")

    ap.set_external_force_provider(broken)
    deadline = time.monotonic() + 2.0
    while ap.running and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not ap.running
    with pytest.raises(RuntimeError, match="rope model bug"):
        ap.stop()


def test_wind_gust_pushes_then_ends(mock_vehicle_factory):
    ap = mock_vehicle_factory(vehicle_params=VehicleParams(drag_coeff=0.5))
    ap.wind([1.0, 0.0, 0.0])  # steady
    ap.pilot_takeoff(1.0)
    time.sleep(1.5)
    p0 = ap.true_position_ned().copy()
    ap.wind([0.0, 6.0, 0.0], duration_s=0.6)
    time.sleep(0.6)
    pushed = ap.true_position_ned() - p0
    assert pushed[1] > 0.02  # blown east before the integrator catches up
    time.sleep(0.2)
    with ap.lock:
        assert ap.px4_vehicle.model.wind_velocity.tolist() == [1.0, 0.0, 0.0]  # back to the steady wind
