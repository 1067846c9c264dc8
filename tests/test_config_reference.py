"""docs/config-reference.md is generated from the settings declarations and must be kept current;
`mission config --explain` prints the same declarations."""
import re
from pathlib import Path

from mission.cli import main
from mission.commands.config import reference_markdown

PAGE = Path(__file__).resolve().parents[1] / "docs" / "config-reference.md"


def test_the_reference_page_is_what_the_declarations_say():
    assert PAGE.read_text() == reference_markdown(), (
        "docs/config-reference.md is stale: mission config --explain all --markdown > docs/config-reference.md")


def test_explain_lists_every_declared_key_with_default_range_and_unit(capsys):
    from mission.servo import ServoSettings
    from planner.declare import declared_keys

    assert main(["config", "--explain", "robot"]) == 0
    out = capsys.readouterr().out
    for k in declared_keys(ServoSettings):
        assert f"servo.{k.field} " in out
    assert re.search(r"servo\.k_c +number, default 0\.5 1/s \[> 0, <= 20\]: ", out)
    assert re.search(r"limits\.peer_timeout\.freeze_after +number, default 0\.3 s ", out)
