"""Shared pytest set-up. Fixture modules live in tests/fixtures/, one per subsystem, and are all
registered here, so a test uses e.g. the `mock_vehicle` fixture without importing anything."""
import os
import re
from pathlib import Path

# MAVLink 2 must be chosen before pymavlink is imported anywhere (DESIGN.md §6).
os.environ.setdefault("MAVLINK20", "1")

pytest_plugins = sorted(
    f"tests.fixtures.{p.stem}" for p in (Path(__file__).parent / "fixtures").glob("*.py") if p.stem != "__init__"
)


# -- tiers ---------------------------------------------------------------------------------------
# `pytest -m "not slow"` (make test-fast) would still import every slow module (MAVSDK, Zenoh, the
# simulation) only to deselect all of its tests: a module marked slow as a whole is not collected.
_WHOLE_MODULE_SLOW = re.compile(r"^pytestmark\s*=.*\bpytest\.mark\.slow\b", re.M)


def pytest_ignore_collect(collection_path: Path, config) -> bool | None:
    if config.getoption("markexpr", "").replace(" ", "") != "notslow" or collection_path.suffix != ".py":
        return None
    try:
        return bool(_WHOLE_MODULE_SLOW.search(collection_path.read_text(encoding="utf-8"))) or None
    except OSError:
        return None
