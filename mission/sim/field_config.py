"""Rehearsal = field: the team's own robot and ground configs, with only what a simulation must change.

    cfg, replaced = sim_robot_config(yaml.safe_load(open("config/robot1.yaml")), "config/robot1.yaml",
                                     autopilot_url="udpin://127.0.0.1:14600", link={...},
                                     log_dir=run / "logs", takeoff_altitude=3.0)

A simulation on one machine cannot use the field's serial port, radio addresses, key file, log folder
or RealSense, and has no pilot to take off. Those keys, and nothing else, are replaced:

    autopilot_url             the world process's mock PX4 (udpin://127.0.0.1:PORT)
    link.prefix/listen/connect/key_file/generate_key/tls
                              loopback endpoints, this run's prefix and fresh key (TLS dropped:
                              loopback only); the team's lease, command age and scouting stay
    log_dir                   the run's folder (copied to the output)
    camera.source             robot 1: synthetic (rendered from the world's truth); worker kept
    auto_takeoff, takeoff_altitude
                              the runner takes off by itself to the plan's start height (in the field
                              the pilot does)

Limits (separation, geofence, GPS fix, battery, tracking), transit, servo and perception settings are
the team's: a plan the field configs would refuse is refused in the rehearsal too. Each replacement
is returned as a line ``robot1: autopilot_url: serial:///dev/ttyAMA0:921600 -> udpin://...`` so the
user sees exactly what differed from the field. Pure: dicts in, dicts out.
"""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

#: the link keys a simulation sets (the rest of the team's link: section is kept)
LINK_KEYS = ("prefix", "listen", "connect", "key_file", "generate_key")


def _show(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(str(v) for v in value) + "]"
    return "(unset)" if value is None else str(value)


def _set(cfg: dict, dotted: str, value: Any, replaced: list[str], who: str) -> None:
    *parents, key = dotted.split(".")
    node = cfg
    for p in parents:
        node = node.setdefault(p, {})
    old = node.get(key)
    if old != value:
        replaced.append(f"{who}: {dotted}: {_show(old)} -> {_show(value)}")
    node[key] = value


def _link(cfg: dict, link: dict, replaced: list[str], who: str) -> None:
    section = cfg.setdefault("link", {})
    for key in LINK_KEYS:
        if key == "generate_key" and not link[key] and not section.get(key):
            continue                     # unset is already "no": nothing replaced
        _set(cfg, f"link.{key}", link[key], replaced, who)
    if "tls" in section:
        section.pop("tls")
        replaced.append(f"{who}: link.tls: removed (loopback simulation)")


def _absolute(cfg: dict, source: Path) -> None:
    """Relative paths of the team's config resolved against its own folder (the copy lives elsewhere)."""
    cam = cfg.get("camera")
    if isinstance(cam, dict) and isinstance(cam.get("recording"), str) and not Path(cam["recording"]).is_absolute():
        cam["recording"] = str((source.resolve().parent / cam["recording"]).resolve())


def sim_robot_config(base: dict, source: str | Path, *, autopilot_url: str, link: dict, log_dir: str | Path,
                     takeoff_altitude: float) -> tuple[dict, list[str]]:
    """The simulation's copy of robot config `base` (read from `source`) and the replacements made.

    link: {prefix, listen, connect, key_file, generate_key}; takeoff_altitude in m."""
    if not isinstance(base, dict):
        raise ValueError(f"{source}: a robot config must be a mapping")
    cfg = copy.deepcopy(base)
    _absolute(cfg, Path(source))
    who = f"robot{cfg.get('robot', '?')}"
    replaced: list[str] = []
    _set(cfg, "autopilot_url", autopilot_url, replaced, who)
    _link(cfg, link, replaced, who)
    _set(cfg, "log_dir", str(log_dir), replaced, who)
    _set(cfg, "auto_takeoff", True, replaced, who)
    _set(cfg, "takeoff_altitude", round(float(takeoff_altitude), 2), replaced, who)
    camera = cfg.get("camera") if isinstance(cfg.get("camera"), dict) else {}
    if camera.get("source", "none") != "none":
        _set(cfg, "camera.source", "synthetic", replaced, who)
        if cfg["camera"].pop("recording", None) is not None:
            replaced.append(f"{who}: camera.recording: removed")
            cfg["camera"].pop("loop", None)
    return cfg, replaced


def sim_ground_config(base: dict, *, link: dict) -> tuple[dict, list[str]]:
    """The simulation's copy of ground config `base`: only its link replaced."""
    if not isinstance(base, dict):
        raise ValueError("a ground config must be a mapping")
    cfg = copy.deepcopy(base)
    replaced: list[str] = []
    _link(cfg, link, replaced, "ground")
    return cfg, replaced
