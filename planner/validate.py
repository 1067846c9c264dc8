"""Reading untrusted YAML/JSON input with errors that name the file, the key and the cause.

Scenario files (planner), robot configs (mission) and plan files are all read through `Section`:
each key is read once with its type and range; `Section.done()` then rejects every key that was not
read, so a misspelt key is an error instead of a silently ignored setting.

    with Section.from_yaml("robot1.yaml") as cfg:      # done() runs on exit
        rate = cfg.number("setpoint_rate_hz", 50.0, min=1.0, max=250.0)
        limits = cfg.section("limits")
        ...
        limits.done()

An `InputError` reads like ``scenario.yaml: robots.max_roll_deg: must be <= 60, got 75``.
"""
from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Sequence

if TYPE_CHECKING:
    import numpy as np

# numpy and yaml are imported where they are used: the ground commands (`mission status`) read
# their config through this module and start without either


class InputError(ValueError):
    """Bad user input. `key` is the dotted path of the offending key, `source` the file."""

    def __init__(self, message: str, key: str | None = None, source: str | Path | None = None):
        self.message, self.key, self.source = message, key, str(source) if source else None
        where = ": ".join(p for p in (self.source, key) if p)
        super().__init__(f"{where}: {message}" if where else message)


_REQUIRED: Any = object()


def read_input(path: str | Path) -> bytes:
    """The bytes of an input file; a missing or unreadable file is an `InputError` naming it."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", source=path) from None


def load_yaml(path: str | Path) -> Any:
    """Parse a YAML file; a missing file or a syntax error is an `InputError` naming the file."""
    import yaml

    path = Path(path)
    text = read_input(path)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise InputError(f"not valid YAML{at}: {getattr(exc, 'problem', exc)}", source=path) from None


class Section:
    """A mapping of settings with its key path, read key by key with types and ranges checked."""

    def __init__(self, data: Any, path: str = "", source: str | Path | None = None):
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise InputError(f"must be a mapping of keys, got {type(data).__name__}", path or None, source)
        self.data: dict = data
        self.path = path
        self.source = source
        self._read: set[str] = set()
        #: every key this mapping may have, when a declaration (planner.declare) says so
        self.declared: set[str] | None = None

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_yaml(cls, path: str | Path) -> "Section":
        return cls(load_yaml(path), "", path)

    def __enter__(self) -> "Section":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.done()

    # -- errors ---------------------------------------------------------------------------------
    def key_path(self, key: str | int) -> str:
        if isinstance(key, int):
            return f"{self.path}[{key}]"
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str | int | None, message: str) -> InputError:
        return InputError(message, self.key_path(key) if key is not None else (self.path or None), self.source)

    # -- access ---------------------------------------------------------------------------------
    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        """The value as parsed (marked as read); `default` when absent, an error when required."""
        self._read.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                typo = self._misspelt(key)
                if typo is not None:
                    raise self.error(typo, f"unknown key (did you mean {key!r}? it is required)")
                raise self.error(key, "missing (required)")
            return default
        return self.data[key]

    def number(
        self,
        key: str,
        default: Any = _REQUIRED,
        *,
        min: float | None = None,
        max: float | None = None,
        min_exclusive: bool = False,
        integer: bool = False,
        allow_none: bool = False,
    ) -> Any:
        value = self.raw(key, default)
        if value is None and allow_none:
            return None
        return check_number(value, self.key_path(key), self.source, min=min, max=max,
                            min_exclusive=min_exclusive, integer=integer)

    def vector(self, key: str, n: int = 3, default: Any = _REQUIRED) -> np.ndarray:
        value = self.raw(key, default)
        return check_vector(value, n, self.key_path(key), self.source)

    def string(self, key: str, default: Any = _REQUIRED, choices: Iterable[str] | None = None) -> Any:
        value = self.raw(key, default)
        if value is None and default is None:
            return None
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def section(self, key: str, default: Any = _REQUIRED) -> "Section":
        """A nested mapping; ``default={}`` makes the whole section optional."""
        return Section(self.raw(key, default), self.key_path(key), self.source)

    def sequence(self, key: str, default: Any = _REQUIRED, *, min_len: int = 0) -> list:
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise self.error(key, f"must be a list, got {type(value).__name__}")
        if len(value) < min_len:
            raise self.error(key, f"needs at least {min_len} entries, got {len(value)}")
        return value

    def _misspelt(self, key: str) -> str | None:
        """A key of the data that looks like a misspelling of the missing `key`: not read yet and not
        declared. Without a declaration only a close match counts (z_max is no typo of z_min)."""
        candidates = [str(k) for k in self.data if k not in self._read
                      and (self.declared is None or k not in self.declared)]
        hits = difflib.get_close_matches(key, candidates, n=1, cutoff=0.6 if self.declared is not None else 0.8)
        return hits[0] if hits else None

    def done(self) -> None:
        """Reject keys that were never read: they are typos or settings this version ignores."""
        unknown = [k for k in self.data if k not in self._read]
        if unknown:
            key = str(unknown[0])
            known = sorted(str(k) for k in self._read | (self.declared or set()))
            hint = difflib.get_close_matches(key, known, n=1)
            msg = "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else "")
            if known:
                msg += f"; known keys here: {', '.join(known)}"
            raise self.error(key, msg)


def check_number(
    value: Any,
    key: str,
    source: str | Path | None = None,
    *,
    min: float | None = None,
    max: float | None = None,
    min_exclusive: bool = False,
    integer: bool = False,
) -> Any:
    """A finite real (or int) within [min, max]; `InputError` naming `key` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"must be a number, got {value!r}", key, source)
    if integer and not float(value).is_integer():
        raise InputError(f"must be an integer, got {value!r}", key, source)
    if not math.isfinite(value):
        raise InputError(f"must be finite, got {value!r}", key, source)
    if min is not None and (value <= min if min_exclusive else value < min):
        raise InputError(f"must be {'>' if min_exclusive else '>='} {min:g}, got {value:g}", key, source)
    if max is not None and value > max:
        raise InputError(f"must be <= {max:g}, got {value:g}", key, source)
    return int(value) if integer else float(value)


def check_vector(value: Any, n: int, key: str, source: str | Path | None = None) -> np.ndarray:
    """A list of `n` finite numbers as a float array of shape (n,)."""
    import numpy as np

    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != n:
        raise InputError(f"must be a list of {n} numbers, got {value!r}", key, source)
    return np.array([check_number(v, f"{key}[{i}]", source) for i, v in enumerate(value)], dtype=float)


def check_array(value: Any, shape: Sequence[int | None], key: str, source: str | Path | None = None) -> np.ndarray:
    """A float array of the given shape (None = any length), all finite."""
    import numpy as np

    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError("must be an array of numbers", key, source) from None
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "x".join("N" if s is None else str(s) for s in shape)
        raise InputError(f"must have shape {want}, got {'x'.join(map(str, arr.shape)) or 'scalar'}", key, source)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        where = f"{key}[{']['.join(str(int(i)) for i in bad)}]"
        raise InputError(f"contains NaN or infinite values (first {where} = {arr[tuple(bad)]})", key, source)
    return arr
