"""The configs shipped with the project: config/ of the source tree, or its installed copy.

    shipped("robot1.yaml")                      # .../config/robot1.yaml
    shipped("scenarios/water_channel.yaml")

From a source checkout (also an editable install) the files are the tree's ``config/``; an installed
wheel carries the same files as data files under ``<prefix>/share/litter-rope/config``
(pyproject.toml ``[tool.setuptools.data-files]``), so `mission simulate` works without the source.
"""
from __future__ import annotations

import sys
from pathlib import Path

#: where a wheel installs config/ (relative to sys.prefix); pyproject.toml's data-files say the same
INSTALLED = Path("share") / "litter-rope" / "config"


def config_dir() -> Path:
    """The folder of the shipped configs (raises FileNotFoundError when neither copy exists)."""
    tree = Path(__file__).resolve().parents[1] / "config"
    for candidate in (tree, Path(sys.prefix) / INSTALLED, Path(sys.base_prefix) / INSTALLED):
        if (candidate / "robot1.yaml").is_file():
            return candidate
    raise FileNotFoundError(f"the shipped configs are missing: neither {tree} nor {Path(sys.prefix) / INSTALLED}")


def shipped(name: str) -> Path:
    """The shipped config file `name` (relative to config/, e.g. ``ground.yaml``)."""
    return config_dir() / name


def resolve_scenario(value: str | Path) -> Path:
    """A scenario path as given, or, when no such file exists, the shipped scenario of that name
    (``water_channel`` or ``water_channel.yaml``), so an installed `mission simulate water_channel` works."""
    p = Path(value)
    if p.exists() or p.parent != Path("."):
        return p
    name = p.name if p.suffix else p.name + ".yaml"
    try:
        candidate = config_dir() / "scenarios" / name
    except FileNotFoundError:
        return p
    return candidate if candidate.is_file() else p
