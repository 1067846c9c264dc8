"""`link:` section of a robot or ground config -> `LinkSettings` -> `zenoh.Config`.

    link:
      prefix: litter                  # key prefix; each robot pair on a shared network has its own
      listen: [tcp/0.0.0.0:7447]      # endpoints this node listens on
      connect: [tcp/192.168.1.11:7447, tcp/192.168.1.12:7447]   # endpoints of the other nodes
      key_file: /etc/litter/link.key  # shared HMAC key (relative: to the config file's folder)
      generate_key: false             # simulation only: create key_file on first use
      command_max_age_s: 10           # a robot refuses commands issued longer ago than this
      lease_ms: 1000                  # a frozen peer is detected after ~this long
      multicast_scouting: false       # true only on a trusted LAN; endpoints stay explicit
      open_delay_ms: 500              # opening waits up to this for the configured peers to connect
      freshness_s: 1.0                # telemetry (poses, states, corrections, acks) sent longer ago (or
                                      # further ahead, by the sender's clock) than this is refused
      plan_max_bytes: 8000000         # a plan message larger than this is refused before it is read
      tls:                            # the field default (scripts/make-link-certs.sh makes the files);
        root_ca: ca.pem               # CA that signed the other nodes' certificates
        cert: node.pem                # this node's certificate (mutual TLS when cert+key given)
        key: node-key.pem
        access_control: true          # with mutual TLS: Zenoh's ACL limits what each certificate's
                                      # node may publish on the prefix (see `access_control`)

Zenoh configuration built (DESIGN §7): mode peer, explicit listen/connect endpoints, multicast
scouting off unless asked, gossip on (so peers learn of each other through any connection),
``transport/link/tx/lease`` = lease_ms, timestamping on, and a connect retry period capped at 1 s
so a restarted peer is reconnected within about a second, and Zenoh's own receive limit
``transport/link/rx/max_message_size`` = plan_max_bytes + 64 KiB (a larger message is dropped by
Zenoh before Python sees it; the per-key limits of `mission.link.session` act on the rest).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from planner.declare import read_settings, setting
from planner.validate import Section

from . import keys

#: Zenoh's receive limit is the plan limit plus this (the signature header, Zenoh's own framing)
RX_MARGIN_BYTES = 65536

PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


def _base(section: Section) -> Path:
    """The folder relative paths are resolved against: the config file's."""
    return Path(section.source).resolve().parent if section.source else Path.cwd()


def _tls_file(section: Section, key: str) -> Path | None:
    """The path of a TLS file; its existence is checked when the link opens (`to_zenoh_config`)."""
    value = section.string(key) if key == "root_ca" else section.string(key, None)
    return None if value is None else _resolve(_base(section), value)


@dataclass(frozen=True)
class TlsSettings:
    """TLS files (checked when the link opens, so a config can be read on a computer without them)
    and whether Zenoh's access control is applied (mutual TLS only: it matches certificate names)."""

    root_ca: Path = setting(doc="CA that signed the other nodes' certificates", parse=_tls_file, kind="path")
    cert: Path | None = setting(None, "this node's certificate (mutual TLS when cert and key are given)",
                                parse=_tls_file, kind="path")
    key: Path | None = setting(None, "this node's private key (mode 600)", parse=_tls_file, kind="path")
    access_control: bool = setting(True, "Zenoh's ACL: each certificate may publish only its own node's keys "
                                         "(mutual TLS only)")

    @classmethod
    def _check(cls, v: dict, section: Section) -> None:
        if (v["cert"] is None) != (v["key"] is None):
            raise section.error("cert" if v["cert"] is None else "key", "cert and key go together")
        v["access_control"] = v["access_control"] and v["cert"] is not None

    def missing(self) -> list[tuple[str, Path]]:
        """The (key, path) of the files that do not exist."""
        files = (("root_ca", self.root_ca), ("cert", self.cert), ("key", self.key))
        return [(k, p) for k, p in files if p is not None and not p.is_file()]


#: The certificates' common names (scripts/make-link-certs.sh): one per node.
NODE_NAMES = ("ground", "robot1", "robot2")
#: Zenoh 1.x ACL message kinds (zenoh.io/docs/manual/access-control)
_RECEIVE = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_SEND = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]


def access_control(prefix: str) -> dict:
    """Zenoh's `access_control` section for a pair on `prefix` (mutual TLS): by default nothing is
    allowed; a node whose certificate's common name is "ground", "robot1" or "robot2" may subscribe
    and query anything under the prefix, and publish only its own keys: the ground
    ``{p}/ground/**``, robot i ``{p}/robot{i}/**`` and the plan it re-serves (reply, queryable on
    ``{p}/ground/plan``), each its own liveliness token ``{p}/alive/<node>``. Applied on ingress by
    every node, so a stolen robot certificate cannot speak for the other robot or the ground."""
    everything = [f"{prefix}/**"]
    rules = [{"id": "egress", "permission": "allow", "flows": ["egress"], "messages": _RECEIVE + _SEND,
              "key_exprs": everything},
             {"id": "receive", "permission": "allow", "flows": ["ingress"], "messages": _RECEIVE,
              "key_exprs": everything}]
    policies = []
    for node in NODE_NAMES:
        own = [f"{prefix}/{node}/**", f"{prefix}/alive/{node}"]
        if node != "ground":
            own.append(f"{prefix}/ground/plan")      # robots re-serve the ground's signed plan
        rules.append({"id": f"send-{node}", "permission": "allow", "flows": ["ingress"],
                      "messages": _SEND, "key_exprs": own})
        policies.append({"id": f"policy-{node}", "rules": ["egress", "receive", f"send-{node}"],
                         "subjects": [node]})
    subjects = [{"id": node, "cert_common_names": [node]} for node in NODE_NAMES]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _prefix(section: Section, key: str) -> str:
    prefix = section.string(key, "litter")
    try:
        keys.check_prefix(prefix)
    except ValueError as exc:
        raise section.error(key, str(exc)) from None
    return prefix


def _key_file(section: Section, key: str) -> Path:
    if not section.has(key):
        section.string(key)              # a misspelt key_file is named as such
    return _resolve(_base(section), section.string(key))


@dataclass(frozen=True)
class LinkSettings:
    """The Zenoh link of a robot or the ground (section `link`)."""

    prefix: str = setting("litter", "key prefix; each robot pair sharing a network has its own", parse=_prefix,
                          kind="string")
    listen: tuple[str, ...] = setting((), "endpoints this node listens on (PROTOCOL/HOST:PORT)",
                                      parse=lambda s, k: _endpoints(s, k), kind="list of endpoints")
    connect: tuple[str, ...] = setting((), "endpoints of the other nodes", parse=lambda s, k: _endpoints(s, k),
                                       kind="list of endpoints")
    key_file: Path | None = setting(doc="the shared HMAC key file of ground and robots (relative: to this "
                                        "file's folder)", parse=_key_file, kind="path",
                                    factory=lambda: None, required=True)
    generate_key: bool = setting(False, "simulation only: create key_file on first use")
    command_max_age_s: float = setting(10.0, "a robot refuses commands signed longer ago than this", unit="s",
                                       min=1.0, max=300.0)
    lease_ms: int = setting(1000, "a frozen peer is declared gone after about this long", unit="ms",
                            min=100, max=60000)
    multicast_scouting: bool = setting(False, "true only on a trusted LAN; the endpoints stay explicit")
    tls: TlsSettings | None = setting(None, "TLS (tls/ or quic/ endpoints): encryption and mutual authentication")
    open_delay_ms: int = setting(500, "opening waits up to this for the configured peers to connect (Zenoh's "
                                      "scouting/delay)", unit="ms", min=0, max=10000)
    freshness_s: float = setting(1.0, "authenticated telemetry older (or further in the future) than this, by "
                                      "the sender's clock, is refused", unit="s", min=0.05, max=30.0)
    plan_max_bytes: int = setting(8_000_000, "largest plan message read; larger ones are refused before any "
                                             "decoding", unit="bytes", min=10_000, max=500_000_000)

    # -- parsing -------------------------------------------------------------------------------
    @classmethod
    def from_section(cls, section: Section) -> "LinkSettings":
        """Parse a `link:` mapping; errors name the file and the key (``link.connect[1]``)."""
        return read_settings(cls, section)

    @classmethod
    def _check(cls, v: dict, section: Section) -> None:
        if not v["listen"] and not v["connect"]:
            raise section.error(None, "needs at least one endpoint in listen or connect")
        uses_tls = any(e.startswith(("tls/", "quic/")) for e in v["listen"] + v["connect"])
        if uses_tls and v["tls"] is None:
            raise section.error("tls", "tls/ or quic/ endpoints need a tls: section (root_ca, cert, key)")

    # -- zenoh ---------------------------------------------------------------------------------
    def to_zenoh_config(self):
        """The `zenoh.Config` of this node."""
        import zenoh

        c = zenoh.Config()

        def put(key: str, value) -> None:
            c.insert_json5(key, json.dumps(value))

        put("mode", "peer")
        put("listen/endpoints", list(self.listen))
        put("connect/endpoints", list(self.connect))
        put("connect/retry", {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2})
        put("scouting/multicast/enabled", self.multicast_scouting)
        put("scouting/gossip/enabled", True)
        put("scouting/delay", self.open_delay_ms)
        put("transport/link/tx/lease", self.lease_ms)
        put("timestamping/enabled", True)
        put("transport/link/rx/max_message_size", int(self.plan_max_bytes) + RX_MARGIN_BYTES)
        if self.tls is not None:
            if missing := self.tls.missing():
                raise FileNotFoundError("; ".join(f"link.tls.{k}: file not found: {p}" for k, p in missing)
                                        + " (make the certificates with scripts/make-link-certs.sh)")
            put("transport/link/tls/root_ca_certificate", str(self.tls.root_ca))
            if self.tls.cert is not None:
                put("transport/link/tls/listen_certificate", str(self.tls.cert))
                put("transport/link/tls/listen_private_key", str(self.tls.key))
                put("transport/link/tls/connect_certificate", str(self.tls.cert))
                put("transport/link/tls/connect_private_key", str(self.tls.key))
                put("transport/link/tls/enable_mtls", True)
                if self.tls.access_control:
                    put("access_control", access_control(self.prefix))
        return c

    def load_key(self) -> bytes:
        """The shared key (generated first when `generate_key`); `KeyFileError` names the file."""
        from .auth import KeyFileError, load_key

        if self.key_file is None:
            raise KeyFileError("link.key_file is not set")
        return load_key(self.key_file, create=self.generate_key)


def _resolve(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() else (base / p)


def _endpoints(section: Section, key: str) -> tuple[str, ...]:
    values = section.sequence(key, [])
    out = []
    for i, e in enumerate(values):
        where = f"{key}[{i}]"
        if not isinstance(e, str):
            raise section.error(where, f"must be a string like tcp/127.0.0.1:7447, got {e!r}")
        proto, sep, addr = e.partition("/")
        if not sep or proto not in PROTOCOLS or not addr:
            raise section.error(where, f"must look like PROTOCOL/ADDRESS:PORT with PROTOCOL one of "
                                       f"{', '.join(PROTOCOLS)}, got {e!r}")
        if proto != "unixsock-stream":
            host, colon, port = addr.split("#")[0].rpartition(":")
            if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
                raise section.error(where, f"needs HOST:PORT with a port 0-65535, got {e!r}")
        out.append(e)
    return tuple(out)
