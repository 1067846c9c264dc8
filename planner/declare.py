"""Settings declared once: a dataclass field says its key, default, range, unit and meaning; one
reader (`read_settings`) checks a YAML mapping against it, and `explain` documents it.

    @dataclass(frozen=True)
    class ServoSettings:
        k_c: float = setting(0.5, "designed decay rate of the shape error", unit="1/s",
                             min=0.0, min_exclusive=True, max=20.0)
        window: int = setting(30, "estimates in the sliding integration window", min=1, max=100_000)

    servo = read_settings(ServoSettings, section)     # section: planner.validate.Section

What the type annotation says decides how a value is read: ``bool``, ``int`` (an integer number),
``float``, ``str`` (``choices=`` restricts it), ``np.ndarray`` / ``tuple[float, ...]`` (a list of
numbers; ``n=`` or the default's length), ``X | None`` (``null`` allowed), a dataclass whose fields
are declared (a nested section, optional unless it has required keys). A key can differ from the
field name (``key="yaw_rate_deg"``) and can be dotted (``key="tracking_error.max"``: the value lives
in the sub-mapping ``tracking_error``). ``deg=True``: degrees in the file, radians in the dataclass.
Anything else is read by a ``parse(section, key)`` function given in the declaration.

Rules between keys are a classmethod ``_check(cls, values, section)`` of the dataclass: it gets the
values read (by field name), may raise ``section.error(key, message)`` or change ``values``.

Errors are those of `planner.validate.Section` (``servo.k_c: must be > 0, got -1``); unknown keys
are rejected naming the closest declared one (``servo.windw: unknown key (did you mean 'window'?)``),
and so is a misspelt required key (``hook_refernce: unknown key (did you mean 'hook_reference'? it
is required)``). Fields without a declaration are not keys (derived values a hook may fill).
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, Callable, Optional

from planner.validate import _REQUIRED as _SECTION_REQUIRED
from planner.validate import Section

_META = "setting"


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: The default of a key that must be given.
REQUIRED: Any = _Required()


@dataclass(frozen=True)
class Spec:
    """The declaration of one key (kept in the dataclass field's metadata)."""

    doc: str = ""
    unit: str = ""
    min: Optional[float] = None
    max: Optional[float] = None
    min_exclusive: bool = False
    choices: Optional[tuple] = None
    key: Optional[str] = None            # the YAML key when it is not the field name (may be dotted)
    deg: bool = False                    # degrees in the file, radians in the dataclass
    n: Optional[int] = None              # vector length
    parse: Optional[Callable[[Section, str], Any]] = None   # custom reader: parse(section, key) -> value
    kind: str = ""                       # shown by explain for a custom `parse` ("list of endpoints")
    required: bool = False
    expand: tuple = ()                   # (sub-key, declared class) pairs explain lists under a `parse` key


def setting(default: Any = REQUIRED, doc: str = "", *, unit: str = "", min: Optional[float] = None,
            max: Optional[float] = None, min_exclusive: bool = False, choices=None, key: Optional[str] = None,
            deg: bool = False, n: Optional[int] = None, parse: Optional[Callable[[Section, str], Any]] = None,
            kind: str = "", factory: Optional[Callable[[], Any]] = None, required: bool = False,
            expand: tuple = ()) -> Any:
    """A dataclass field declared as a settings key. `default` REQUIRED: the key must be given (the
    field then has no default either); `required=True`: the file must give it although the
    dataclass has a default (for code that builds one directly); `factory`: a default made per
    instance (arrays, sections)."""
    spec = Spec(doc, unit, min, max, min_exclusive, tuple(choices) if choices is not None else None, key, deg, n,
                parse, kind, required or (default is REQUIRED and factory is None), tuple(expand))
    meta = {_META: spec}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    if default is REQUIRED:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict, set)):
        raise TypeError("a mutable default needs factory=")
    return dataclasses.field(default=default, metadata=meta)


# -- the declaration of a class ---------------------------------------------------------------------
@dataclass(frozen=True)
class Key:
    """One declared key of a settings class: its field, path and how it is read."""

    field: str
    path: tuple[str, ...]                # the YAML key, split at dots
    spec: Spec
    kind: str                            # bool | int | float | str | vector | section | parse
    nullable: bool
    sub: Optional[type]                  # the nested settings class (kind section)
    default: Any                         # REQUIRED, a value, or a factory's product


def declared_keys(cls: type) -> list[Key]:
    """The declared keys of settings dataclass `cls`, in field order."""
    cached = cls.__dict__.get("__declared_keys__")
    if cached is not None:
        return cached
    hints = typing.get_type_hints(cls)
    keys = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_META)
        if spec is None:
            continue
        kind, nullable, sub = _kind(hints[f.name], spec)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = REQUIRED
        keys.append(Key(f.name, tuple((spec.key or f.name).split(".")), spec, kind, nullable, sub, default))
    type.__setattr__(cls, "__declared_keys__", keys)
    return keys


def _kind(tp: Any, spec: Spec) -> tuple[str, bool, Optional[type]]:
    nullable = False
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        nullable = True
        rest = [a for a in args if a is not type(None)]
        tp = rest[0] if len(rest) == 1 else tp
    if spec.parse is not None or spec.kind:
        return "parse", nullable, None
    if tp is bool:
        return "bool", nullable, None
    if tp is int:
        return "int", nullable, None
    if tp is float:
        return "float", nullable, None
    if tp is str:
        return "str", nullable, None
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return "section", nullable, tp
    origin = typing.get_origin(tp)
    if origin is tuple or getattr(tp, "__name__", "") == "ndarray":
        return "vector", nullable, None
    raise TypeError(f"no reader for a setting of type {tp!r}: give parse=")


# -- reading ----------------------------------------------------------------------------------------
def read_settings(cls: type, section: Section, **given: Any):
    """An instance of `cls` from `section`, every declared key checked; `section.done()` is called
    (unknown keys are errors). `given`: values of fields that are not read from the file, or that the
    caller read itself (a declared key given is taken as read)."""
    keys = declared_keys(cls)
    section.declared = {k.path[0] for k in keys}
    subs: dict[str, Section] = {}
    values: dict[str, Any] = dict(given)
    for k in keys:
        if k.field in given and len(k.path) == 1:   # read by the caller
            section._read.add(k.path[0])
            continue
        owner = section
        for part in k.path[:-1]:
            if part not in subs:
                subs[part] = owner.section(part, {})
                subs[part].declared = {q.path[len(k.path) - 1] for q in keys if q.path[:-1] == k.path[:-1]}
            owner = subs[part]
        values[k.field] = _read_one(owner, k.path[-1], k)
    check = getattr(cls, "_check", None)
    if check is not None:
        check(values, section)
    for sub in subs.values():
        sub.done()
    section.done()
    return cls(**values)


def _read_one(sec: Section, name: str, k: Key) -> Any:
    spec, default = k.spec, k.default
    if k.kind == "section":
        if default is REQUIRED:
            return read_settings(k.sub, sec.section(name))
        if k.nullable and sec.has(name) and sec.data[name] is None:
            sec.raw(name)
            return None
        if k.nullable and not sec.has(name):
            sec.raw(name, None)
            return default
        return read_settings(k.sub, sec.section(name, {}))
    if k.kind == "parse":
        if spec.parse is None:
            raise TypeError(f"{k.field}: declared without a parse function; the caller must give it")
        return spec.parse(sec, name)
    if k.nullable and sec.has(name) and sec.data[name] is None:
        sec.raw(name)
        return None
    if k.kind == "bool":
        return sec.boolean(name, default)
    if k.kind == "str":
        if default is None:
            return sec.string(name, None, choices=spec.choices)
        return sec.string(name, default, choices=spec.choices)
    file_default = _SECTION_REQUIRED if default is REQUIRED or spec.required else _file_value(default, spec)
    if k.kind == "vector":
        if default is None and not sec.has(name):
            return sec.raw(name, None)
        value = sec.vector(name, _length(k), file_default)
        value = value * (math.pi / 180.0) if spec.deg else value
        return tuple(float(v) for v in value) if isinstance(default, tuple) else value
    # int, float
    value = sec.number(name, file_default, min=spec.min, max=spec.max, min_exclusive=spec.min_exclusive,
                       integer=k.kind == "int", allow_none=k.nullable)
    if value is not None and spec.deg:
        value = math.radians(value)
    return value


def _length(k: Key) -> int:
    return k.spec.n or (len(k.default) if k.default is not REQUIRED and k.default is not None else 3)


def _file_value(value: Any, spec: Spec) -> Any:
    """A dataclass value as written in the file (degrees for deg keys, lists for vectors)."""
    if value is None:
        return None
    if spec.deg:
        if isinstance(value, (tuple, list)):
            return [math.degrees(v) for v in value]
        return math.degrees(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


# -- documentation ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class KeyDoc:
    key: str          # dotted, from the root given to explain
    type: str
    default: str      # as written in the file; "required" for a key that must be given
    range: str
    unit: str
    doc: str


def explain(cls: type, prefix: str = "") -> list[KeyDoc]:
    """One `KeyDoc` per declared key of `cls`, nested sections expanded, keys prefixed by `prefix`."""
    out = []
    for k in declared_keys(cls):
        key = ".".join(p for p in (prefix, *k.path) if p)
        if k.kind == "section":
            if k.spec.doc:
                default = "required" if k.default is REQUIRED else ("optional" if k.nullable else "{}")
                out.append(KeyDoc(key, "section", default, "", "", k.spec.doc))
            out.extend(explain(k.sub, key))
            continue
        out.append(KeyDoc(key, _type_text(k), _default_text(k), _range_text(k.spec), k.spec.unit, k.spec.doc))
        for sub, sub_cls in k.spec.expand:
            out.extend(explain(sub_cls, key + sub if sub.startswith("[") else ".".join(p for p in (key, sub) if p)))
    return out


def _type_text(k: Key) -> str:
    if k.kind == "vector":
        text = f"list of {_length(k)} numbers"
    else:
        text = {"bool": "bool", "int": "integer", "float": "number", "str": "string",
                "parse": k.spec.kind or "see description"}[k.kind]
    if k.spec.choices and k.kind == "str":
        text = " | ".join(map(str, k.spec.choices))
    return text + (" or null" if k.nullable else "")


def _default_text(k: Key) -> str:
    if k.default is REQUIRED or k.spec.required:
        return "required"
    value = _file_value(k.default, k.spec)
    if value is None:
        return "null"
    if dataclasses.is_dataclass(value):
        return "{}"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{}" if not value else "see description"
    return str(value)


def _range_text(spec: Spec) -> str:
    lo = "" if spec.min is None else f"{'>' if spec.min_exclusive else '>='} {spec.min:g}"
    hi = "" if spec.max is None else f"<= {spec.max:g}"
    if spec.choices and spec.kind:
        return "one of " + ", ".join(map(str, spec.choices))
    return ", ".join(p for p in (lo, hi) if p)


def markdown_table(rows: list[KeyDoc]) -> str:
    """The rows as a Markdown table (key, type, default, range, unit, meaning)."""
    lines = ["| key | type | default | range | unit | meaning |", "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        cells = [f"`{r.key}`", r.type, f"`{r.default}`" if r.default not in ("required", "optional", "") else
                 r.default, r.range, r.unit, r.doc]
        cells = [c.replace("|", "\\|") for c in cells]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def closest(name: str, candidates) -> Optional[str]:
    """The candidate closest to `name` (difflib), None when none is close."""
    hits = difflib.get_close_matches(name, [str(c) for c in candidates], n=1)
    return hits[0] if hits else None
