"""The altitude datum is checked before taking control (issue 12): world_origin.alt_m and the
vehicle's EKF origin altitude are both AMSL; 50 m apart (an ellipsoidal height entered for the base,
as the config once said) and `prepare` is refused naming both altitudes -- pure rule, and end to end
with a real runner, real MAVSDK and a mock PX4 whose origin is 50 m below what the config says."""
import asyncio

import pytest

from mission import ground
from mission.link.session import Link
from mission.safety import datum_violation
from tests.runner_e2e_rig import BASE, make_robot, short_plan, wait_until


def test_datum_rule_names_both_altitudes_beyond_the_tolerance():
    assert datum_violation(None, 10.0) is None
    assert datum_violation((30.0, 25.0), 10.0) is None
    why = datum_violation((80.0, 30.0), 10.0)
    assert why.startswith("world_origin.alt_m is 80.0 m AMSL but the vehicle's EKF origin is at 30.0 m AMSL: "
                          "50.0 m apart (limits.datum_tolerance 10 m)")
    assert datum_violation((float("nan"), 30.0), 10.0) is not None


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_a_50_m_datum_offset_refuses_prepare_naming_both_altitudes(mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    wrong = {"lat_deg": BASE.lat_deg, "lon_deg": BASE.lon_deg, "alt_m": BASE.alt_m + 50.0}   # the ellipsoidal height
    rigs = {1: make_robot(1, plan, mock_vehicle_factory, link_net, tmp_path, world_origin=wrong),
            2: make_robot(2, plan, mock_vehicle_factory, link_net, tmp_path)}
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    async with Link(link_net.settings("ground"), "ground") as glink:
        for rig in rigs.values():
            rig.start(connect_timeout=20.0)
        try:
            await ground.push_plan(glink, plan.to_dict(), signer, timeout=15.0)
            for rig in rigs.values():
                rig.ap.pilot_takeoff(1.6)
            await wait_until(lambda: all(r.runner.state.value == "waiting_takeoff" and r.runner.last_telemetry is not None
                                         and r.runner.last_telemetry.in_air for r in rigs.values()), 20.0,
                             "both in the air with the plan")
            with pytest.raises(ground.GroundError) as refused:
                await ground.start(glink, signer, lead_s=0.6, timeout=10.0)
            msg = str(refused.value)
            assert "robot1" in msg and "world_origin.alt_m is" in msg and "m AMSL but the vehicle's EKF origin is at" in msg
            assert f"{BASE.alt_m + 50.0:.1f} m AMSL" in msg and f"{BASE.alt_m:.1f} m AMSL" in msg
            await asyncio.sleep(0.3)
            assert rigs[1].runner.counters.setpoints_sent == 0 and rigs[1].ap.mode != "OFFBOARD"
        finally:
            for rig in rigs.values():
                await rig.finish()
