"""Authentication of plans and commands: HMAC-SHA256 with a shared key, a monotonic counter per
sender and a replay guard per receiver.

Wire form of a signed message (bytes)::

    b"litter-signed/1\n" + hex(mac) (64 chars) + b"\n" + payload
    mac = HMAC-SHA256(key, key_expression + b"\0" + payload)

The MAC covers the Zenoh key expression it is published on, so a signed command cannot be
replayed as a plan, nor a plan of one robot pair (prefix "litter") onto another pair sharing the
key ("pair-b"). The payload is the message JSON (`mission.link.messages`), which carries the
sender's counter.

Counter: the ground signs with ``max(last + 1, unix time in µs)``, the last value persisted next to
the key file (``<key_file>.counter``, locked while updated). Either half keeps it monotonic across
restarts: the persisted value when the clock was set back, the clock when the file was lost.

Replay guard (receiver): a message is accepted only if its counter is greater than the last one
accepted on that stream (plans and commands are separate streams); an identical re-delivery of the
accepted message (same counter) is reported as a duplicate, not an attack. A runner persists its
guards (``ReplayGuard.persisted``), so a restart does not reopen the door to captured messages.

Telemetry (poses, states, corrections, acks) is sealed with the same key by `mission.link.envelope`.

Key file: one line of hex, at least 32 bytes (64 hex digits), e.g. ``openssl rand -hex 32 > link.key
&& chmod 600 link.key``. Shorter keys are refused; a key file readable by group/others is a
warning (it is a secret shared by the ground and both robots).
"""
from __future__ import annotations

import binascii
import hashlib
import hmac
import json
import logging
import os
import secrets
import stat
import time
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

MIN_KEY_BYTES = 32
MAGIC = b"litter-signed/1\n"
_MAC_HEX = 64


class KeyFileError(ValueError):
    """The key file is missing, unreadable, malformed or too short; the message names the file."""


class AuthError(ValueError):
    """A signed message failed verification; `reason` is one short phrase for the log line."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


# -- key file --------------------------------------------------------------------------------------
def parse_key(text: str, source: str = "key") -> bytes:
    """The key bytes from the key file's text (hex, whitespace ignored)."""
    compact = "".join(text.split())
    if not compact:
        raise KeyFileError(f"{source}: empty key file (expected at least {MIN_KEY_BYTES} bytes as hex; "
                           f"make one with: openssl rand -hex {MIN_KEY_BYTES} > {source})")
    try:
        key = binascii.unhexlify(compact)
    except (binascii.Error, ValueError):
        raise KeyFileError(f"{source}: not a hex key (expected {2 * MIN_KEY_BYTES}+ hex digits on one line; "
                           f"make one with: openssl rand -hex {MIN_KEY_BYTES} > {source})") from None
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f"{source}: key too short: {len(key)} bytes, at least {MIN_KEY_BYTES} needed")
    return key


def load_key(path: str | Path, *, create: bool = False) -> bytes:
    """Read the shared key from `path`. With `create` (simulation configs only) a missing key file
    is generated first, race-free: of several processes starting at once, all end up with the key
    of the one that created the file first."""
    path = Path(path)
    if create and not path.exists():
        generate_key_file(path)
    try:
        st = path.stat()
        text = path.read_text()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: key file not found (every node needs the same key file; "
                           f"make one with: openssl rand -hex {MIN_KEY_BYTES} > {path}; chmod 600 {path})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"{path}: cannot read key file: {getattr(exc, 'strerror', None) or exc}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("key file %s is accessible by group/others (mode %o): run chmod 600 %s",
                    path, stat.S_IMODE(st.st_mode), path)
    return parse_key(text, str(path))


def generate_key_file(path: str | Path) -> bool:
    """Write a fresh random key to `path` (mode 600) unless it exists; True if this call created it.

    Written to a temporary file, then hard-linked into place: the link fails if another process
    won the race, and nobody ever reads a half-written key."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_hex(MIN_KEY_BYTES) + "\n")
            f.flush()
            os.fsync(f.fileno())
        try:
            os.link(tmp, path)
        except FileExistsError:
            return False
        log.info("generated a new link key in %s", path)
        return True
    finally:
        tmp.unlink(missing_ok=True)


# -- signing ---------------------------------------------------------------------------------------
def mac(key: bytes, key_expr: str, payload: bytes) -> bytes:
    """HMAC-SHA256 over the key expression and the payload (32 bytes)."""
    return hmac.new(key, key_expr.encode() + b"\0" + bytes(payload), hashlib.sha256).digest()


def sign(key: bytes, key_expr: str, payload: bytes) -> bytes:
    """The signed wire form of `payload` for publication on `key_expr`."""
    return MAGIC + mac(key, key_expr, payload).hex().encode() + b"\n" + bytes(payload)


def verify(key: bytes, key_expr: str, data: bytes) -> bytes:
    """The payload of a signed message, or `AuthError` (unsigned, malformed, bad signature)."""
    data = bytes(data)
    if not data.startswith(MAGIC):
        raise AuthError("unsigned (no litter-signed/1 header)")
    head = data[len(MAGIC):len(MAGIC) + _MAC_HEX + 1]
    if len(head) != _MAC_HEX + 1 or head[-1:] != b"\n":
        raise AuthError("malformed signature header")
    try:
        got = binascii.unhexlify(head[:-1])
    except (binascii.Error, ValueError):
        raise AuthError("malformed signature header") from None
    payload = data[len(MAGIC) + _MAC_HEX + 1:]
    if not hmac.compare_digest(got, mac(key, key_expr, payload)):
        raise AuthError("bad signature (tampered, or signed with another key or for another key expression)")
    return payload


# -- counters --------------------------------------------------------------------------------------
class MonotonicCounter:
    """The sender's counter: ``max(last + 1, unix µs)``, persisted in `path` when given.

    The file holds one decimal integer. It is locked (fcntl) while read and rewritten, so two ground
    commands started at once (push and abort) never sign with the same counter."""

    def __init__(self, path: str | Path | None = None, clock=time.time_ns):
        self.path = Path(path) if path is not None else None
        self._clock = clock
        self._last = 0

    @classmethod
    def next_to_key(cls, key_file: str | Path) -> "MonotonicCounter":
        key_file = Path(key_file)
        return cls(key_file.with_name(key_file.name + ".counter"))

    def next(self) -> int:
        now_us = self._clock() // 1000
        if self.path is None:
            self._last = max(self._last + 1, now_us)
            return self._last
        try:
            return self._next_persisted(now_us)
        except OSError as exc:
            log.warning("cannot persist the link counter in %s (%s): using the clock only", self.path,
                        exc.strerror or exc)
            self._last = max(self._last + 1, now_us)
            return self._last

    def _next_persisted(self, now_us: int) -> int:
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        with os.fdopen(fd, "r+") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            text = f.read().strip()
            try:
                stored = int(text) if text else 0
            except ValueError:
                log.warning("%s: unreadable counter %r, restarting from the clock", self.path, text[:40])
                stored = 0
            value = max(stored + 1, self._last + 1, now_us)
            f.seek(0)
            f.truncate()
            f.write(f"{value}\n")
            f.flush()
            os.fsync(f.fileno())
        self._last = value
        return value


@dataclass
class ReplayGuard:
    """Per-stream replay guard of a receiver. `last` is the counter of the last accepted message,
    `digest` what it carried (plans: a re-delivery of that very plan after a restart is not a replay).

    With `path`, the guard is persisted (JSON, written atomically on every acceptance) and read back
    when a runner starts: a runner that restarts still refuses every plan and command older than the
    newest it accepted before (issue 11: a captured plan or abort replayed to fresh runners)."""

    last: int | None = None
    digest: str | None = None
    path: Path | None = None

    @classmethod
    def persisted(cls, path: str | Path) -> "ReplayGuard":
        """The guard stored in `path` (a fresh one when the file is missing; unreadable: warned)."""
        path = Path(path)
        guard = cls(path=path)
        try:
            data = json.loads(path.read_text())
            last = data.get("last")
            if last is not None and (isinstance(last, bool) or not isinstance(last, int) or last < 0):
                raise ValueError(f"bad counter {last!r}")
            digest = data.get("digest")
            guard.last, guard.digest = last, digest if isinstance(digest, str) else None
        except FileNotFoundError:
            pass
        except (OSError, ValueError, AttributeError) as exc:
            log.warning("replay guard %s unreadable (%s): starting without one", path, exc)
        return guard

    def check(self, counter: int) -> str | None:
        """None when `counter` is new, else the reason it is refused."""
        if self.last is None or counter > self.last:
            return None
        if counter == self.last:
            return f"replayed (counter {counter} already accepted)"
        return f"older than the accepted one (counter {counter} < {self.last})"

    def accept(self, counter: int, digest: str | None = None) -> None:
        if self.last is not None and (counter < self.last or counter == self.last and
                                      (digest is None or digest != self.digest)):
            raise ValueError(f"counter {counter} is not newer than {self.last}")
        self.last, self.digest = counter, digest
        if self.path is not None:
            self._save()

    def _save(self) -> None:
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps({"last": self.last, "digest": self.digest}) + "\n")
            os.replace(tmp, self.path)
        except OSError as exc:
            log.warning("cannot persist the replay guard in %s (%s): a restart forgets it", self.path,
                        exc.strerror or exc)
            tmp.unlink(missing_ok=True)
