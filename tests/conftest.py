"""Shared pytest set-up. Fixture modules live in tests/fixtures/, one per subsystem, and are all
registered here, so a test uses e.g. the `mock_vehicle` fixture without importing anything."""
import os
from pathlib import Path

# MAVLink 2 must be chosen before pymavlink is imported anywhere (DESIGN.md §6).
os.environ.setdefault("MAVLINK20", "1")

pytest_plugins = sorted(
    f"tests.fixtures.{p.stem}" for p in (Path(__file__).parent / "fixtures").glob("*.py") if p.stem != "__init__"
)
