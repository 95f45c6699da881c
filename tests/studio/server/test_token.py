"""The access token: never a known one, never a short one; the image generates one unless given."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from studio.server.exceptions import WeakToken
from studio.server.service import MIN_TOKEN_CHARS, TOKEN_ENV, StudioConfig

ROOT = Path(__file__).resolve().parents[3]


def test_off_loopback_without_a_token_a_random_one_is_generated(monkeypatch):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    first = StudioConfig(host="0.0.0.0").resolved_token()
    second = StudioConfig(host="0.0.0.0").resolved_token()
    assert first and second and first != second and len(first) >= MIN_TOKEN_CHARS


def test_on_loopback_without_a_token_none_is_required(monkeypatch):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert StudioConfig(host="127.0.0.1").resolved_token() is None


@pytest.mark.parametrize("where", ["config", "env"])
def test_a_token_shorter_than_16_characters_is_refused(monkeypatch, where):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    if where == "env":
        monkeypatch.setenv(TOKEN_ENV, "change-me")
        config = StudioConfig(host="0.0.0.0")
    else:
        config = StudioConfig(host="0.0.0.0", token="change-me")
    with pytest.raises(WeakToken, match="at least 16 characters, got 9"):
        config.resolved_token()
    long_enough = "x" * MIN_TOKEN_CHARS
    monkeypatch.setenv(TOKEN_ENV, long_enough)
    assert StudioConfig(host="0.0.0.0").resolved_token() == long_enough


def test_studio_serve_with_a_short_token_exits_with_one_line_before_binding(tmp_path):
    env = {**os.environ, TOKEN_ENV: "short", "MUJOCO_GL": "egl"}
    done = subprocess.run([sys.executable, "-m", "studio", "serve", "--port", "0", "--viser-port", "0",
                           "--data", str(tmp_path)], capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert done.returncode == 2
    assert done.stderr.strip() == (f"studio serve: error: ${TOKEN_ENV} must be at least 16 characters, got 5 "
                                   f"(unset it and the studio generates one off loopback)")


def test_the_image_sets_no_token_so_each_container_generates_its_own():
    dockerfile = (ROOT / "Dockerfile").read_text()
    env_lines = [line for line in dockerfile.splitlines() if re.match(r"\s*ENV\b", line)]
    assert env_lines and not any(TOKEN_ENV in line for line in env_lines)
    assert re.search(r'CMD \[.*"--host", "0\.0\.0\.0"', dockerfile)  # off loopback: the token is required
    assert "VOLUME" in dockerfile and "/data" in dockerfile
