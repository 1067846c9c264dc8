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


# -- two workers (`make test-parallel`: pytest-xdist, `-n 2 --dist loadgroup`) ---------------------
# The system tests (real processes, MAVSDK/Zenoh rigs, real-time flights) keep to real time: they
# run one after the other on one worker (one xdist group), as in a serial run, while the other
# worker takes the unit tier and the slow tests that only compute (no clock, no socket: renderings,
# fast simulations, planning). Without xdist nothing changes.
_COMPUTE_ONLY = frozenset({
    "test_perception_hardset", "test_perception_pipeline", "test_perception_track", "test_perception_bias",
    "test_perception_warm", "test_simulate_fast", "test_shape", "test_plan", "test_plan_command", "test_dynamics",
    "test_servo", "test_fit", "test_rope", "test_estimate_command", "test_log_command", "test_sim_report",
    "test_sim_coupled_world", "test_datum", "test_leader_step", "test_runner_core", "test_safety",
    "test_foxglove_log", "test_installed_package", "test_lazy_imports", "test_flightlog", "test_river_world",
})


def pytest_collection_modifyitems(config, items) -> None:
    if not config.pluginmanager.hasplugin("xdist"):
        return
    import pytest

    for item in items:
        if item.get_closest_marker("slow") and item.module.__name__.rsplit(".", 1)[-1] not in _COMPUTE_ONLY:
            item.add_marker(pytest.mark.xdist_group("system"))
