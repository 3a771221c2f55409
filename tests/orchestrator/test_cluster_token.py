"""Ray 2.61 requires a token on every cluster: a command given a cluster's address checks that
this machine has one, in Ray's order of sources, before it writes anything."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.cluster import ClusterTokenError, check_token

SOURCES = ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE")

CASES = {
    "nothing": ({}, None, True),
    "~/.ray/auth_token": ({}, "f1542d9d", False),
    "an empty ~/.ray/auth_token": ({}, "\n", True),
    "RAY_AUTH_TOKEN": ({"RAY_AUTH_TOKEN": "f1542d9d"}, None, False),
    "RAY_AUTH_TOKEN_PATH to a token": ({"RAY_AUTH_TOKEN_PATH": "named"}, None, False),
    # Ray reads a named file instead of ~/.ray/auth_token, and aborts when it holds nothing.
    "RAY_AUTH_TOKEN_PATH to no file": ({"RAY_AUTH_TOKEN_PATH": "missing"}, "f1542d9d", True),
    "RAY_AUTH_MODE=disabled": ({"RAY_AUTH_MODE": "disabled"}, None, False),
    "RAY_AUTH_MODE=token": ({"RAY_AUTH_MODE": "token"}, None, True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_token_from_any_of_rays_sources_passes_and_none_is_refused(
    case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    env, home_token, refused = CASES[case]
    for name in SOURCES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    if home_token is not None:
        (tmp_path / ".ray").mkdir()
        (tmp_path / ".ray" / "auth_token").write_text(home_token)
    (tmp_path / "named").write_text("f1542d9d\n")
    for name, value in env.items():
        monkeypatch.setenv(name, str(tmp_path / value) if name.endswith("PATH") else value)
    if not refused:
        check_token("head:6379")
        return
    with pytest.raises(ClusterTokenError, match=r"the Ray cluster at head:6379 needs its token"):
        check_token("head:6379")
