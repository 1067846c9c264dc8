"""Output paths checked before any work starts, and files written so that a crash leaves no half.

    out = writable_dir(args.out, "--out")            # creates it; InputError (exit 2) naming the path
    path = writable_file(args.output, "--output")    # its folder exists and is writable; not a folder
    with atomic_file(path) as f: ...                 # written to path's folder, renamed over it at the end

A long run that fails only when it writes its result loses the run; so every command checks its
output paths first, and says which one and why (`planner.validate.InputError`: the CLI exits 2).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator, Optional

from planner.validate import InputError


def _probe(folder: Path, what: str, key: Optional[str], source=None) -> None:
    """Can a file be created in `folder`? (os.access is not enough: read-only mounts, /proc.)"""
    try:
        fd, name = tempfile.mkstemp(prefix=".write-test-", dir=folder)
    except OSError as exc:
        raise InputError(f"{what} {folder} is not writable ({exc.strerror or exc})", key, source) from None
    os.close(fd)
    os.unlink(name)


def writable_dir(path: str | Path, key: Optional[str] = None, *, create: bool = True, source=None) -> Path:
    """`path` as a folder this process can write into, created when missing (with its parents).

    Raises InputError naming `key` (the option or config key; `source`: the config file) and the
    path: an existing file, a folder that cannot be created, or one that is not writable."""
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise InputError(f"{p} is a file, not a folder", key, source)
    if create:
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the folder {p} ({exc.strerror or exc})", key, source) from None
    elif not p.is_dir():
        raise InputError(f"folder not found: {p}", key, source)
    _probe(p, "the folder", key, source)
    return p


def writable_file(path: str | Path, key: Optional[str] = None) -> Path:
    """`path` as a file that can be written: not a folder, its folder exists (or can be created) and
    is writable. Nothing is created but that folder."""
    p = Path(path).expanduser()
    if p.is_dir() or str(path).endswith(os.sep):
        raise InputError(f"{p} is a folder; give a file name", key)
    writable_dir(p.parent if str(p.parent) else Path("."), key)
    return p


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "wb") -> Iterator:
    """Write `path` all or nothing: a hidden temporary file next to it, fsynced and renamed over
    `path` when the block ends normally; removed on an exception (including KeyboardInterrupt)."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
