"""`studio bench teleop --json`: pose-stream latency and control-loop timing under load.

Starts ``studio serve`` in its own process on free loopback ports, connects 5 viewers (each
a state socket and a 3D-view socket, like a browser tab), streams an IMU-style pose stream
at 60 Hz for 10 s, and reports the server's own figures (server clock): latency from a pose
message's arrival to the control loop applying the command made from it, the 20 Hz loop's
period, and missed deadlines.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import viser
import websockets

from studio.core.progress import bar
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD
from studio.teleop.retarget import joint_angles_to_segments

N_VIEWERS = 5
POSE_RATE_HZ = 60.0
STREAM_S = 10.0
# A slow reach-and-back inside the demonstrator's workspace (rad amplitude per joint).
_AMPLITUDE_RAD = np.array([0.35, 0.25, 0.2, -0.5, 0.3, 0.2, 0.1, 0.3, 0.3, -0.2, -0.4, -0.2, 0.15, -0.1])


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class _Api:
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


def _frame(seq: int, t_s: float) -> str:
    q = INITIAL_JOINT_ANGLES_RAD + _AMPLITUDE_RAD * 0.5 * (1.0 - np.cos(2.0 * np.pi * t_s / 5.0))
    segments = {k: [round(float(v), 7) for v in wxyz] for k, wxyz in joint_angles_to_segments(q).items()}
    return json.dumps({"t": t_s, "seq": seq, "segments": segments})


async def _viewer(base_ws: str, viser_port: int, index: int, stop: asyncio.Event, counts: list[int]) -> None:
    """One browser tab's worth of traffic: the 20 Hz state stream and the 3D view's stream."""
    async with websockets.connect(f"{base_ws}/ws/state?client_id=bench-viewer-{index}", max_size=None) as state, \
            websockets.connect(f"ws://127.0.0.1:{viser_port}/c/bench-viewer-{index}", max_size=None,
                               subprotocols=[f"viser-v{viser.__version__}"], compression=None) as view:

        async def drain(ws) -> None:
            async for _ in ws:
                counts[index] += 1

        tasks = [asyncio.create_task(drain(state)), asyncio.create_task(drain(view))]
        await stop.wait()
        for task in tasks:
            task.cancel()


async def _stream(base_ws: str, json_output: bool) -> int:
    async with websockets.connect(f"{base_ws}/ws/pose?client_id=bench-operator", max_size=None) as ws:
        start = time.monotonic()
        await ws.send(_frame(0, 0.0))
        await ws.send('{"type": "calibrate"}')
        while True:  # wait for the calibration to be confirmed
            notice = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
            if notice.get("code") == "calibrated":
                break
        reader = asyncio.create_task(_discard(ws))
        progress = bar(int(STREAM_S * POSE_RATE_HZ), desc="streaming poses", json_output=json_output, unit="frame")
        seq = 1
        start = time.monotonic()
        next_t = start
        while next_t - start < STREAM_S:
            await ws.send(_frame(seq, next_t - start))
            seq += 1
            progress.update(1)
            next_t += 1.0 / POSE_RATE_HZ
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        progress.close()
        reader.cancel()
        return seq - 1


async def _discard(ws) -> None:
    async for _ in ws:
        pass


async def _measure(http: _Api, port: int, viser_port: int, json_output: bool) -> dict[str, Any]:
    base_ws = f"ws://127.0.0.1:{port}"
    stop = asyncio.Event()
    counts = [0] * N_VIEWERS
    viewers = [asyncio.create_task(_viewer(base_ws, viser_port, i, stop, counts)) for i in range(N_VIEWERS)]
    await asyncio.sleep(1.0)  # let every viewer receive its first scene
    http.post("/api/stats/reset")
    sent = await _stream(base_ws, json_output)
    stats = http.get("/api/stats")
    stop.set()
    await asyncio.gather(*viewers, return_exceptions=True)
    return {"frames_sent": sent, "stats": stats, "viewer_messages": counts}


def run(json_output: bool = False) -> dict[str, Any]:
    """Run the benchmark; returns the figures (``studio bench`` prints them as one JSON object).
    ``json_output``: ``--json`` was asked (no progress bar when stdout is a pipe)."""
    port, viser_port = _free_port(), _free_port()
    with tempfile.TemporaryDirectory(prefix="studio-bench-teleop-") as tmp:
        log_path = Path(tmp) / "serve.log"
        env = {k: v for k, v in os.environ.items() if k != "STUDIO_TOKEN"}
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "studio", "serve", "--host", "127.0.0.1", "--port", str(port),
                 "--viser-port", str(viser_port), "--data", str(Path(tmp) / "episodes")],
                stdout=log, stderr=subprocess.STDOUT, env=env)
        try:
            http = _Api(f"http://127.0.0.1:{port}")
            _wait_healthy(http, proc, log_path)
            viser_port = http.get("/api/config")["viser_port"]
            http.post("/api/source", {"source": "pose_stream"})
            result = asyncio.run(_measure(http, port, viser_port, json_output))
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    stats = result["stats"]
    return {
        "latency_ms_p50": _round(stats["pose_latency_ms_p50"]),
        "latency_ms_p99": _round(stats["pose_latency_ms_p99"]),
        "control_period_ms_p99": _round(stats["control_period_ms_p99"]),
        "missed_deadlines": stats["missed_deadlines"],
        "viewers": N_VIEWERS,
        "control_period_ms_p50": _round(stats["control_period_ms_p50"]),
        "slice_work_ms_p99": _round(stats["slice_work_ms_p99"]),
        "latency_samples": stats["pose_latency_samples"],
        "pose_frames_sent": result["frames_sent"],
        "pose_rate_hz": POSE_RATE_HZ,
        "stream_s": STREAM_S,
        "control_steps": stats["control_steps"],
        "scene_updates_per_s": _round(stats["scene_updates_per_s"]),
        "viewer_messages_received": sum(result["viewer_messages"]),
        "cpu_count": os.cpu_count(),
    }


def _wait_healthy(http: _Api, proc: subprocess.Popen, log_path: Path, timeout_s: float = 90.0) -> None:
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


def _round(value: float | None) -> float | None:
    return None if value is None else round(float(value), 3)
