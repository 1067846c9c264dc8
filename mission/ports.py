"""Free loopback ports for the sessions and processes one machine starts (simulation, tests, benchmarks).

A port the kernel gave to a socket bound to ("127.0.0.1", 0) is free until the socket closes; ports
asked for together are held open together, so they are distinct. Another process may still take one
between this call and its use: callers that start servers on them retry or fail with a clear error.
"""
from __future__ import annotations

import socket


def free_ports(n: int, kind: int = socket.SOCK_STREAM) -> list[int]:
    """`n` distinct loopback ports free right now, TCP (`socket.SOCK_STREAM`) or UDP (`SOCK_DGRAM`)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """One loopback port free right now (see `free_ports`)."""
    return free_ports(1, kind)[0]
