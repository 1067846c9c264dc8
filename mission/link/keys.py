"""Zenoh key expressions of the link, one function per key, all under one configurable prefix.

Several pairs of robots share a network by using different prefixes (``litter``, ``pair-b``...).
A prefix is one or more chunks separated by ``/``; chunks are non-empty and contain none of the
Zenoh wildcard/reserved characters ``* $ ? #`` (so a prefix can never match another pair's keys).

    {prefix}/robot{i}/pose         Pose, 50 Hz, each robot            (world frame)
    {prefix}/robot{i}/state        State, on change and >= 1 Hz       (heartbeat for the ground)
    {prefix}/robot{i}/ack          PlanAck: the robot's verdict (accepted, or rejected with reasons)
    {prefix}/robot1/correction     Correction, 30 Hz, robot 1 -> robot 2
    {prefix}/robot1/litter         LitterTracks, ~5 Hz, robot 1's tracks of the floating litter
    {prefix}/ground/plan           signed PlanMessage (put + queryable for late joiners)
    {prefix}/ground/command        signed Command (prepare / start / abort)
    {prefix}/alive/{node}          liveliness token of each node (ground, robot1, robot2)
"""
from __future__ import annotations

import re

ROBOTS = (1, 2)
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_prefix(prefix: str) -> str:
    """`prefix` itself when valid, else ValueError saying what is wrong."""
    if not isinstance(prefix, str) or not prefix:
        raise ValueError("must be a non-empty string")
    for chunk in prefix.split("/"):
        if not _CHUNK.match(chunk):
            raise ValueError(
                f"{prefix!r} is not a valid key prefix: chunks separated by '/' may hold only letters, "
                "digits, '_', '-', '.' (no empty chunk, no wildcard)")
    return prefix


def _robot(i: int) -> str:
    if i not in ROBOTS:
        raise ValueError(f"robot must be 1 or 2, got {i!r}")
    return f"robot{i}"


def pose(prefix: str, robot: int) -> str:
    return f"{prefix}/{_robot(robot)}/pose"


def state(prefix: str, robot: int) -> str:
    return f"{prefix}/{_robot(robot)}/state"


def ack(prefix: str, robot: int) -> str:
    return f"{prefix}/{_robot(robot)}/ack"


def correction(prefix: str) -> str:
    return f"{prefix}/robot1/correction"


def litter_tracks(prefix: str) -> str:
    """Robot 1's litter tracks (mission.litter_tracker), sealed."""
    return f"{prefix}/robot1/litter"


def plan(prefix: str) -> str:
    return f"{prefix}/ground/plan"


def command(prefix: str) -> str:
    return f"{prefix}/ground/command"


def amendment(prefix: str) -> str:
    """Plan amendments in flight (planner/replan.py), sealed by the ground."""
    return f"{prefix}/ground/amendment"


def alive(prefix: str, node: str) -> str:
    """Liveliness token of `node` ("ground", "robot1", "robot2")."""
    return f"{prefix}/alive/{node}"


def alive_all(prefix: str) -> str:
    """The key expression matching every node's liveliness token."""
    return f"{prefix}/alive/*"
