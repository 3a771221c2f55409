"""Checking a Ray address before anything is written, without importing Ray (the commands that
only read the database must not pay for it)."""

from __future__ import annotations

import os
import socket
from pathlib import Path
from urllib.parse import urlparse


class ClusterUnreachableError(ConnectionError):
    """Nothing listens at the Ray address a user gave."""


class ClusterTokenError(ConnectionError):
    """The Ray cluster needs the token this machine lacks, or refused the one it has (Ray 2.61
    requires one on every cluster, `RAY_AUTH_MODE=token`)."""


TOKEN_HOW = (
    "copy the head's ~/.ray/auth_token (`ray get-auth-token` on the head prints it) to "
    "~/.ray/auth_token here or into RAY_AUTH_TOKEN; RAY_AUTH_MODE=disabled only where every "
    "node of the cluster runs without a token"
)
"""How a user gives this machine the cluster's token: the end of every `ClusterTokenError`."""


class RayLostError(ConnectionError):
    """The coordinator's own Ray node (its raylet) died: no task can run or report until a new
    Ray starts, so the run is interrupted, not failed: no failure is recorded (the attempts in
    flight stay counted, as after Ctrl-C)."""


def check_address(address: str, *, timeout: float = 3.0) -> None:
    """Fail fast, with a clear message, when nothing listens at a Ray address, or when this
    machine has no token for it (`check_token`)."""
    if address == "local":
        return
    if address == "auto" or address.startswith("ray://"):
        check_token(address)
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
    check_token(address)


def check_token(address: str) -> None:
    """`ClusterTokenError` when Ray's token mode is on (`RAY_AUTH_MODE`, `token` unless set) and
    none of the token's sources that Ray reads, in its order, gives one: `RAY_AUTH_TOKEN`, the
    file `RAY_AUTH_TOKEN_PATH` names, ~/.ray/auth_token. Without it Ray refuses to connect only
    once the command has written its run; a token the cluster does not accept is refused by Ray
    itself (`orchestrator.dispatcher.init_ray`)."""
    if os.environ.get("RAY_AUTH_MODE", "token") == "disabled" or os.environ.get("RAY_AUTH_TOKEN"):
        return
    named = os.environ.get("RAY_AUTH_TOKEN_PATH")
    path = Path(named) if named else Path.home() / ".ray" / "auth_token"
    try:
        if path.read_text().strip():
            return
    except OSError:
        pass
    where = f"RAY_AUTH_TOKEN_PATH names {path}, which holds none" if named else f"nor {path}"
    raise ClusterTokenError(
        f"the Ray cluster at {address} needs its token and this machine has no RAY_AUTH_TOKEN, "
        f"{where}: {TOKEN_HOW}"
    )
