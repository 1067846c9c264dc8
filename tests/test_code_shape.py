"""Rules of the code's shape that a reader relies on (issue 17)."""
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _attributes_set_outside_init(path: Path, cls_name: str) -> dict:
    tree = ast.parse(path.read_text())
    cls = next(c for c in tree.body if isinstance(c, ast.ClassDef) and c.name == cls_name)
    in_init, elsewhere = set(), {}
    for f in cls.body:
        if not isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for n in ast.walk(f):
            if isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store) and isinstance(n.value, ast.Name) \
                    and n.value.id == "self":
                (in_init.add(n.attr) if f.name == "__init__" else elsewhere.setdefault(n.attr, f.name))
    return {a: f for a, f in elsewhere.items() if a not in in_init}


def test_the_runner_declares_every_attribute_in_init():
    """Runner's state is all in __init__ (None until run() makes it), so no code path tests hasattr."""
    assert _attributes_set_outside_init(ROOT / "mission" / "runner.py", "Runner") == {}
    assert not re.search(r"hasattr\(self\s*,", (ROOT / "mission" / "runner.py").read_text())


def test_logreport_uses_no_private_helper_of_the_simulation():
    text = (ROOT / "mission" / "logreport.py").read_text()
    assert "mission.sim" not in text
