"""Checking a Ray address before anything is written, without importing Ray (the commands that
only read the database must not pay for it)."""

from __future__ import annotations

import socket
from urllib.parse import urlparse


class ClusterUnreachableError(ConnectionError):
    """Nothing listens at the Ray address a user gave."""


class RayLostError(ConnectionError):
    """The coordinator's own Ray node (its raylet) died: no task can run or report until a new
    Ray starts, so the run is interrupted, not failed, and no job attempt is spent on it."""


def check_address(address: str, *, timeout: float = 3.0) -> None:
    """Fail fast, with a clear message, when nothing listens at a Ray address."""
    if address in ("auto", "local") or address.startswith("ray://"):
        return
    parsed = urlparse(f"//{address}")
    host, port = parsed.hostname, parsed.port or 6379
    try:
        with socket.create_connection((host or "127.0.0.1", port), timeout=timeout):
            pass
    except OSError as exc:
        raise ClusterUnreachableError(
            f"no Ray cluster listens at {address} ({exc.strerror or exc}); start one with "
            "`ray start --head` or leave out --address to run locally"
        ) from None
