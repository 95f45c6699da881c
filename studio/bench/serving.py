"""`studio serve` in its own process on free loopback ports, for the benchmarks that talk to it as a
browser or a script does (so the client's own work never competes with the server's threads)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Api:
    """The few REST calls the benchmark makes (stdlib only: the bench runs without test extras)."""

    def __init__(self, base_url: str) -> None:
        self.base_url = base_url

    def _call(self, path: str, body: dict | None, method: str) -> dict:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(self.base_url + path, data=data, method=method,
                                         headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=30) as response:
            return json.loads(response.read() or b"{}")

    def get(self, path: str) -> dict:
        return self._call(path, None, "GET")

    def post(self, path: str, body: dict | None = None) -> dict:
        return self._call(path, body if body is not None else {}, "POST")


    def get_bytes(self, path: str, params: dict | None = None) -> bytes:
        query = f"?{urllib.parse.urlencode(params)}" if params else ""
        with urllib.request.urlopen(self.base_url + path + query, timeout=30) as response:
            return response.read()


@contextlib.contextmanager
def served(data_dir: Path, log_path: Path) -> Iterator[tuple[Api, int]]:
    """Run ``studio serve`` on ``data_dir`` until the block ends; yields its API and HTTP port."""
    port, viser_port = free_port(), free_port()
    env = {k: v for k, v in os.environ.items() if k != "STUDIO_TOKEN"}
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "studio", "serve", "--host", "127.0.0.1", "--port", str(port),
             "--viser-port", str(viser_port), "--data", str(data_dir)],
            stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        http = Api(f"http://127.0.0.1:{port}")
        _wait_healthy(http, proc, log_path)
        yield http, port
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _wait_healthy(http: Api, proc: subprocess.Popen, log_path: Path, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"studio serve exited with {proc.returncode}: {log_path.read_text()[-2000:]}")
        try:
            if http.get("/api/health").get("ok"):
                return
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(0.2)
    raise RuntimeError(f"studio serve did not become healthy in {timeout_s:.0f} s: {log_path.read_text()[-2000:]}")
