"""The Zenoh link between the ground and the two robots (replaces the paper's ROS multimaster).

Modules (one idea each):

- `settings`  -- ``LinkSettings.from_section(section)`` parses the ``link:`` mapping of a robot or
  ground config (prefix, listen/connect endpoints, key_file, generate_key, command_max_age_s,
  lease_ms, multicast_scouting, tls {root_ca, cert, key}); ``to_zenoh_config()`` builds the
  zenoh.Config (peer mode, explicit endpoints, scouting off, lease 1 s, timestamping on).
- `keys`      -- key expressions, one function per key, under the prefix:
  ``{p}/robot{i}/pose | state | ack``, ``{p}/robot1/correction``, ``{p}/ground/plan``,
  ``{p}/ground/command``, liveliness ``{p}/alive/{node}``.
- `messages`  -- frozen dataclasses with ``to_bytes()`` / ``from_bytes()`` (JSON with ``type`` and
  schema version ``v``; `MessageError` names the field): `Pose` (50 Hz, each robot, world frame),
  `Correction` (30 Hz, robot 1 -> robot 2, world frame Δp in m, `seq`, `frozen`), `State` (on change
  and >= 1 Hz: runner state, reason, plan_digest, gps_fix, battery_percent, flight_mode, armed,
  t0), `Command` (prepare | start with t0 | abort; counter, issued_at, plan_digest, reason),
  `PlanMessage` (counter, digest, plan dict), `PlanAck` (robot, digest, counter, accepted, reasons: the robot's verdict on a plan); `plan_digest()`.
- `auth`      -- HMAC-SHA256 sign/verify bound to the key expression, key file loading (>= 32
  bytes hex; generated race-free for simulation configs), the ground's persisted
  `MonotonicCounter`, the receivers' `ReplayGuard`.
- `envelope`  -- `Sealer` / `Opener`: telemetry (poses, states, corrections, acks) sealed with the key,
  a per-sender sequence and the sender's clock; opened (size, MAC, freshness, sequence) before
  decoding; a refusal is `Refused(kind)`.
- `clock`     -- `ClockOffset`: the peers' clock offset from the poses' echoes (NTP-style, symmetric).
- `refusals`  -- `Refusals`: what was refused, counted by kind, one log line per key and interval,
  ``describe(counts)`` -> "312 unsigned poses, 4 replayed commands".
- `receivers` -- robot side, pure: `PlanReceiver.offer(bytes, source) -> Verdict` and
  `CommandReceiver.offer(bytes, now) -> Verdict`: verify, replay-guard, version-check, parse
  (``planner.plan.Plan.from_dict``); a refused message is logged with its cause and changes nothing.
- `session`   -- `Link(settings, node)`, the async context manager around one Zenoh session.

How the runner uses it (robot ``i``, peer ``j``)::

    settings = LinkSettings.from_section(cfg.section("link"))
    key = settings.load_key()
    plans = PlanReceiver(key, settings.prefix)                  # parses with Plan.from_dict
    commands = CommandReceiver(key, settings.prefix, settings.command_max_age_s)
    async with Link(settings, node=f"robot{i}") as link:
        link.follow_plans(plans, robot=i, answer=verdicts.answer)  # puts + late-join queries; the
                                                   # runner core's verdict (PlanVerdicts) is the ack;
                                                   # plans.plan is the newest valid Plan (or None)
        cmd_sub = link.commands_raw()              # for data in cmd_sub.drain(): v = commands.offer(data, time.time())
        peer = link.poses(j)                       # .latest (Pose, authenticated), .age(), .arrival_hooks
        corr = link.corrections()                  # robot 2 only
        ...each tick: link.publish_pose(Pose(...)); link.publish_state(State(...)) on change / 1 Hz
        peer_alive = f"robot{j}" in link.alive     # liveliness: a fast sign of death only (it is not
                                                   # authenticated); life = fresh authenticated poses

`Subscription` (what the subscribe methods return) lives in the loop thread: `latest`,
`received_at` (monotonic), `age()`, `drain()`, ``await next(timeout)``, ``async for``,
``await wait_for(pred, timeout)``, `on_message(fn)`. Zenoh's callback threads only decode and hand
over with ``loop.call_soon_threadsafe``.

Plan delivery survives late joiners and restarts: every node holding an accepted signed plan serves
it through a queryable; a robot queries when it opens and whenever a node joins, and the
`PlanReceiver` drops anything not newer. Plans and commands are put with CongestionControl.BLOCK;
poses and corrections are express and dropped under congestion (only the newest matters).
"""
from .keys import ROBOTS
from .messages import Command, Correction, MessageError, PlanAck, PlanMessage, Pose, State, plan_digest
from .receivers import CommandReceiver, PlanReceiver, Verdict
from .settings import LinkSettings, TlsSettings

__all__ = [
    "ROBOTS", "Command", "Correction", "MessageError", "PlanAck", "PlanMessage", "Pose", "State",
    "plan_digest", "CommandReceiver", "PlanReceiver", "Verdict", "LinkSettings", "TlsSettings",
    "Link", "Subscription", "LinkError",
]


def __getattr__(name):  # zenoh is imported only when the session is used (messages stay light)
    if name in ("Link", "Subscription", "LinkError"):
        from . import session

        return getattr(session, name)
    raise AttributeError(name)
