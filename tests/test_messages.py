"""Link messages: JSON round trips, and malformed input rejected with the field named."""
import hashlib
import json
import math

import numpy as np
import pytest

from mission.link.messages import (SCHEMA_VERSION, Command, Correction, MessageError, PlanAck, PlanMessage, Pose,
                                   State, canonical_json, plan_digest)

D = "ab" * 32

EXAMPLES = [
    Pose(robot=1, t=1.7e9, position=[1.0, -2.5, 3.25], velocity=np.array([0.1, 0.0, -0.2]), yaw=-1.5,
         state="executing", mode="OFFBOARD"),
    Correction(t=1.7e9 + 0.5, seq=42, dp=(0.01, -0.02, 0.0), frozen=True),
    State(robot=2, t=5.0, state="aborted", reason="peer silent 2.0 s", plan_digest=D, gps_fix="rtk_fixed",
          battery_percent=87.5, flight_mode="HOLD", armed=True, t0=3.0),
    Command(kind="start", counter=10**15, issued_at=1.7e9, t0=1.7e9 + 5, plan_digest=D, reason="go"),
    Command(kind="abort", counter=3, issued_at=2.0),
    PlanMessage(counter=7, digest=D, plan={"format": "litter-plan/1", "t": [0.0, 0.1]}),
    PlanAck(robot=1, digest=D, counter=7),
    PlanAck(robot=2, digest=D, counter=7, accepted=False,
            reasons=("planned trajectory at t = 0.00 s: position (-0.6, 3.0) m outside the geofence polygon",)),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg):
    data = msg.to_bytes()
    assert type(msg).from_bytes(data) == msg
    d = json.loads(data)
    # every message is v1 except a plan rejection (v2: a v1-only receiver must not read it as an ack)
    rejection = isinstance(msg, PlanAck) and not msg.accepted
    assert d["type"] == type(msg).TYPE and d["v"] == (2 if rejection else SCHEMA_VERSION)


def test_numpy_inputs_become_plain_json_numbers():
    p = Pose(robot=np.int64(2), t=np.float32(1.5), position=np.arange(3.0), velocity=[0, 0, 0], yaw=0)
    d = json.loads(p.to_bytes())
    assert d["robot"] == 2 and d["position"] == [0.0, 1.0, 2.0] and isinstance(d["t"], float)


def _pose_dict(**changes):
    d = json.loads(EXAMPLES[0].to_bytes())
    d.update(changes)
    return json.dumps(d).encode()


@pytest.mark.parametrize("changes, field", [
    ({"position": [1.0, 2.0]}, "position"),
    ({"position": [1.0, "x", 2.0]}, "position[1]"),
    ({"velocity": "fast"}, "velocity"),
    ({"yaw": None}, "yaw"),
    ({"robot": 3}, "robot"),
    ({"robot": True}, "robot"),
    ({"t": "now"}, "t"),
    ({"v": 2}, "v"),
    ({"type": "state"}, "type"),
])
def test_malformed_pose_names_the_field(changes, field):
    with pytest.raises(MessageError) as err:
        Pose.from_bytes(_pose_dict(**changes))
    assert err.value.field == field
    assert f"pose.{field}" in str(err.value)


def test_missing_field_and_non_finite_and_not_json():
    d = json.loads(EXAMPLES[0].to_bytes())
    del d["yaw"]
    with pytest.raises(MessageError, match="yaw: missing"):
        Pose.from_bytes(json.dumps(d).encode())
    # Python's json writes NaN although JSON has none: a receiver must still refuse it
    with pytest.raises(MessageError, match="t: must be finite"):
        Pose.from_bytes(_pose_dict(t=math.nan))
    for junk in (b"\xff\xfe", b"{not json", b"[1, 2]", b"null"):
        with pytest.raises(MessageError):
            Pose.from_bytes(junk)
    with pytest.raises(MessageError, match="position\\[2\\]: must be finite"):
        Pose(robot=1, t=0, position=[0, 0, math.inf], velocity=[0, 0, 0], yaw=0)


def test_unknown_extra_fields_are_ignored_for_forward_compatibility():
    assert Pose.from_bytes(_pose_dict(new_optional_field=1)) == EXAMPLES[0]


def test_command_rules():
    with pytest.raises(MessageError, match="t0: required for a start"):
        Command(kind="start", counter=1, issued_at=0.0)
    with pytest.raises(MessageError, match="t0: only a start command"):
        Command(kind="prepare", counter=1, issued_at=0.0, t0=5.0)
    with pytest.raises(MessageError, match="kind: must be one of"):
        Command(kind="land", counter=1, issued_at=0.0)
    with pytest.raises(MessageError, match="counter: must be >= 0"):
        Command(kind="abort", counter=-1, issued_at=0.0)
    with pytest.raises(MessageError, match="plan_digest: must be 64"):
        Command(kind="prepare", counter=1, issued_at=0.0, plan_digest="abc")


def test_state_ranges():
    with pytest.raises(MessageError, match="battery_percent"):
        State(robot=1, t=0, state="ready", battery_percent=120)
    with pytest.raises(MessageError, match="plan_digest"):
        State(robot=1, t=0, state="ready", plan_digest="Z" * 64)


def test_plan_digest_is_sha256_of_canonical_json():
    plan = {"b": [1.5, 2], "a": {"y": "é", "x": 1}}
    # by hand: sorted keys at every level, no whitespace, non-ASCII escaped
    text = '{"a":{"x":1,"y":"\\u00e9"},"b":[1.5,2]}'
    expected = hashlib.sha256(text.encode()).hexdigest()
    assert plan_digest(plan) == expected
    assert canonical_json(plan) == text.encode()
    msg = PlanMessage.create(5, plan)
    assert msg.digest == expected and msg.digest_matches()
    assert not PlanMessage(5, expected, {**plan, "b": [1.5, 3]}).digest_matches()
    with pytest.raises(ValueError):
        plan_digest({"x": math.nan})


def test_plan_digest_equals_the_planners_digest(tiny_plan):
    from planner.plan import Plan

    plan = Plan.from_dict({**tiny_plan, "scenario": {"name": "Río Guadalquivir"}})
    d = plan.to_dict()
    assert plan_digest(d) == plan.digest()
    assert Plan.from_dict(d).digest() == plan_digest(d)   # what a robot computes after parsing


def test_plan_digest_checked_on_the_payload_bytes(tiny_plan):
    msg = PlanMessage.create(3, tiny_plan)
    payload = msg.to_bytes()
    # the plan's bytes inside the payload are exactly its canonical JSON, hashed by the receiver
    start = payload.index(b'"plan":') + len(b'"plan":')
    assert payload[start:-1] == canonical_json(tiny_plan)
    assert PlanMessage.from_bytes(payload) == msg and msg.digest_matches(payload)
    forged = PlanMessage(3, plan_digest({**tiny_plan, "rate_hz": 20.0}), tiny_plan)
    assert not forged.digest_matches(forged.to_bytes()) and not forged.digest_matches()
    # another sender's layout (keys in another order, spaces): the slow path still decides right
    other = json.dumps({"plan": tiny_plan, "digest": msg.digest, "counter": 3, "v": 1, "type": "plan"}).encode()
    decoded = PlanMessage.from_bytes(other)
    assert decoded.digest_matches(other)
    assert not PlanMessage(3, "0" * 64, tiny_plan).digest_matches(other)


def test_plan_ack_acceptance_is_the_v1_wire_format_and_a_rejection_is_v2():
    # the exact bytes a v1 robot sent: grounds that predate verdicts still read acceptances
    v1 = '{"type":"plan_ack","v":1,"robot":1,"digest":"%s","counter":7}' % D
    assert PlanAck(robot=1, digest=D, counter=7).to_bytes() == v1.encode()
    assert PlanAck.from_bytes(v1.encode()) == PlanAck(1, D, 7, accepted=True, reasons=())
    rejection = json.loads(PlanAck.rejection(2, D, 8, ["outside the geofence"]).to_bytes())
    assert rejection == {"type": "plan_ack", "v": 2, "robot": 2, "digest": D, "counter": 8, "accepted": False,
                         "reasons": ["outside the geofence"]}
    # a receiver that speaks only v1 (every other message type here) refuses v2
    with pytest.raises(MessageError, match="unsupported schema version 2"):
        State.from_dict({**json.loads(EXAMPLES[2].to_bytes()), "v": 2})
    # and a v1 message carrying a verdict is still read as the verdict it states (never as an ack)
    assert not PlanAck.from_dict({**json.loads(v1), "accepted": False, "reasons": ["x"]}).accepted
    for v in (3, 0, True, "1", None):
        with pytest.raises(MessageError) as err:
            PlanAck.from_dict({**json.loads(v1), "v": v})
        assert err.value.field == "v"


@pytest.mark.parametrize("changes, field", [
    ({"accepted": "no"}, "accepted"),
    ({"accepted": 0}, "accepted"),
    ({"reasons": "outside"}, "reasons"),
    ({"reasons": ["ok", 3]}, "reasons[1]"),
    ({"reasons": ["x" * 513]}, "reasons[0]"),
    ({"reasons": ["x"] * 33}, "reasons"),
    ({"accepted": True, "reasons": ["why?"]}, "reasons"),
])
def test_malformed_plan_ack_names_the_field(changes, field):
    d = {"type": "plan_ack", "v": 2, "robot": 2, "digest": D, "counter": 1, "accepted": False, "reasons": []}
    with pytest.raises(MessageError) as err:
        PlanAck.from_dict({**d, **changes})
    assert err.value.field == field and f"plan_ack.{field}" in str(err.value)


def test_plan_rejection_cuts_overlong_reasons_to_what_the_message_carries():
    ack = PlanAck.rejection(1, D, None, ["y" * 2000] + [f"r{i}" for i in range(40)])
    assert not ack.accepted and len(ack.reasons) == 32
    assert ack.reasons[0] == "y" * 512 and ack.reasons[1:] == tuple(f"r{i}" for i in range(31))
    assert PlanAck.from_bytes(ack.to_bytes()) == ack
