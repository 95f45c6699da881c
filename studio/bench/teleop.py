"""`studio bench teleop --json`: pose-stream latency and control-loop timing under load.

Starts ``studio serve`` in its own process on free loopback ports, connects 5 viewers (each
a state socket and a 3D-view socket, like a browser tab), streams an IMU-style pose stream
at 60 Hz for 10 s, and reports the server's own figures (server clock): latency from a pose
message's arrival to the control loop applying the command made from it, the 20 Hz loop's
period, and missed deadlines.

``during_training``: the same measurement while a training job runs on the same machine: started
in the served studio as the page's Train form starts one (its job runner, the child niced, the
default thread cap; :mod:`studio.bench.training`), measured once it has finished an epoch, each
viewer also following the Jobs view's event stream. The figures add the epoch time of the epochs
that overlapped the measurement, of the same epochs of the same job run alone afterwards (the
studio stopped), and their ratio.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
import websockets

from studio.bench import training
from studio.bench.serving import Api, served
from studio.core.progress import bar
from studio.jobs.runner import NICE_INCREMENT
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD
from studio.teleop.retarget import joint_angles_to_segments

N_VIEWERS = 5
POSE_RATE_HZ = 60.0
STREAM_S = 10.0
# A slow reach-and-back inside the demonstrator's workspace (rad amplitude per joint).
_AMPLITUDE_RAD = np.array([0.35, 0.25, 0.2, -0.5, 0.3, 0.2, 0.1, 0.3, 0.3, -0.2, -0.4, -0.2, 0.15, -0.1])

# the job's start-up (torch, the episodes' images) and an epoch on one shared core
_FIRST_EPOCH_TIMEOUT_S = 180.0


def _frame(seq: int, t_s: float) -> str:
    q = INITIAL_JOINT_ANGLES_RAD + _AMPLITUDE_RAD * 0.5 * (1.0 - np.cos(2.0 * np.pi * t_s / 5.0))
    segments = {k: [round(float(v), 7) for v in wxyz] for k, wxyz in joint_angles_to_segments(q).items()}
    return json.dumps({"t": t_s, "seq": seq, "segments": segments})


async def _viewer(base_ws: str, viser_port: int, index: int, stop: asyncio.Event, counts: list[int],
                  watch_jobs: bool) -> None:
    """One browser tab's worth of traffic: the 20 Hz state stream and the 3D view's stream (and,
    ``watch_jobs``, the Jobs view's event stream: a job's progress and loss curves)."""
    async with contextlib.AsyncExitStack() as sockets:
        streams = [
            await sockets.enter_async_context(websockets.connect(
                f"{base_ws}/ws/state?client_id=bench-viewer-{index}", max_size=None)),
            await sockets.enter_async_context(websockets.connect(
                f"ws://127.0.0.1:{viser_port}/c/bench-viewer-{index}", max_size=None,
                subprotocols=[f"viser-v{viser.__version__}"], compression=None)),
        ]
        if watch_jobs:
            streams.append(await sockets.enter_async_context(websockets.connect(f"{base_ws}/ws/jobs",
                                                                                max_size=None)))

        async def drain(ws) -> None:
            async for _ in ws:
                counts[index] += 1

        tasks = [asyncio.create_task(drain(ws)) for ws in streams]
        await stop.wait()
        for task in tasks:
            task.cancel()


async def _stream(base_ws: str, json_output: bool, rate_hz: float = POSE_RATE_HZ) -> int:
    async with websockets.connect(f"{base_ws}/ws/pose?client_id=bench-operator", max_size=None) as ws:
        start = time.monotonic()
        await ws.send(_frame(0, 0.0))
        await ws.send('{"type": "calibrate"}')
        while True:  # wait for the calibration to be confirmed
            notice = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
            if notice.get("code") == "calibrated":
                break
        reader = asyncio.create_task(_discard(ws))
        progress = bar(int(STREAM_S * rate_hz), desc=f"streaming poses at {rate_hz:g} Hz", json_output=json_output,
                       unit="frame")
        seq = 1
        start = time.monotonic()
        next_t = start
        while next_t - start < STREAM_S:
            await ws.send(_frame(seq, next_t - start))
            seq += 1
            progress.update(1)
            next_t += 1.0 / rate_hz
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        progress.close()
        reader.cancel()
        return seq - 1


async def _discard(ws) -> None:
    async for _ in ws:
        pass


async def _measure(http: Api, port: int, viser_port: int, json_output: bool, watch_jobs: bool,
                   rate_hz: float = POSE_RATE_HZ) -> dict[str, Any]:
    base_ws = f"ws://127.0.0.1:{port}"
    stop = asyncio.Event()
    counts = [0] * N_VIEWERS
    viewers = [asyncio.create_task(_viewer(base_ws, viser_port, i, stop, counts, watch_jobs))
               for i in range(N_VIEWERS)]
    await asyncio.sleep(1.0)  # let every viewer receive its first scene
    http.post("/api/stats/reset")
    started_s = time.time()
    sent = await _stream(base_ws, json_output, rate_hz)
    stats = http.get("/api/stats")
    ended_s = time.time()
    stop.set()
    await asyncio.gather(*viewers, return_exceptions=True)
    return {"frames_sent": sent, "stats": stats, "viewer_messages": counts, "window_s": (started_s, ended_s),
            "rate_hz": rate_hz}


def run_rates(rates_hz: list[float], json_output: bool = False) -> dict[str, Any]:
    """The measurement once per pose-stream rate, one served studio for all (``--rate-hz 30,60,...``):
    ``{"rates": [row per rate], ...}``, each row the figures :func:`run` gives, at its rate."""
    with tempfile.TemporaryDirectory(prefix="studio-bench-teleop-") as tmp:
        with served(Path(tmp) / "episodes", Path(tmp) / "serve.log") as (http, port):
            viser_port = http.get("/api/config")["viser_port"]
            http.post("/api/source", {"source": "pose_stream"})
            rows = [_figures(asyncio.run(_measure(http, port, viser_port, json_output, watch_jobs=False, rate_hz=r)))
                    for r in rates_hz]
    return {"rates": rows, "viewers": N_VIEWERS, "stream_s": STREAM_S, "cpu_count": os.cpu_count(),
            "targets": {"latency_ms_p99": 20, "missed_deadlines": 0}}


def run(json_output: bool = False, during_training: bool = False) -> dict[str, Any]:
    """Run the benchmark; returns the figures (``studio bench`` prints them as one JSON object).

    Args:
        json_output: ``--json`` was asked (no progress bar when stdout is a pipe).
        during_training: Measure while a training job runs (``--during-training``).
    """
    with tempfile.TemporaryDirectory(prefix="studio-bench-teleop-") as tmp:
        data_dir = Path(tmp) / "episodes"
        if during_training:
            training.record_training_set(data_dir)
        job = None
        with served(data_dir, Path(tmp) / "serve.log") as (http, port):
            viser_port = http.get("/api/config")["viser_port"]
            http.post("/api/source", {"source": "pose_stream"})
            if during_training:
                job = training.ServedTrainingJob(http, training.training_form()).start()
            try:
                if job is not None:  # steady training, not its start-up, beside the measurement
                    job.wait_epochs(1, timeout_s=_FIRST_EPOCH_TIMEOUT_S)
                result = asyncio.run(_measure(http, port, viser_port, json_output, watch_jobs=job is not None))
                if job is not None:  # the epoch running as the measurement ended
                    epochs = job.wait_epochs(len(training.read_epochs(job.run_dir)) + 1,
                                             timeout_s=_FIRST_EPOCH_TIMEOUT_S)
            finally:
                if job is not None and job.record is not None:
                    job.stop()
        figures = _figures(result)
        if job is not None:
            figures.update(_training_figures(data_dir, job, epochs, result["window_s"]))
    return figures


def _training_figures(data_dir: Path, served_job: training.ServedTrainingJob, epochs: list[training.Epoch],
                      window_s: tuple[float, float]) -> dict[str, Any]:
    """The job's epochs during the measurement against the same epochs of the same job run alone
    (the same parameters, in the same data folder, the studio stopped)."""
    during = training.overlapping(epochs, *window_s)
    alone = []
    if during:
        numbers = {e.number for e in during}
        with training.TrainingJob(data_dir, served_job.params()) as job:
            last = max(numbers)
            alone = [e for e in job.wait_epochs(last, timeout_s=_FIRST_EPOCH_TIMEOUT_S + 60.0 * last)
                     if e.number in numbers]
    during_s, alone_s = training.median_epoch_s(during), training.median_epoch_s(alone)
    return {
        "job": "train",
        "epoch_s_during": _round(during_s),
        "epoch_s_alone": _round(alone_s),
        "epoch_slowdown": _round(during_s / alone_s) if during_s and alone_s else None,
        "epochs_compared": [e.number for e in during],
        "job_threads": served_job.record["threads"],
        "job_nice": NICE_INCREMENT,
        "job_episodes": training.TRAINING_EPISODES,
    }


def _figures(result: dict[str, Any]) -> dict[str, Any]:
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
        "pose_rate_hz": result.get("rate_hz", POSE_RATE_HZ),
        "stream_s": STREAM_S,
        "control_steps": stats["control_steps"],
        "scene_updates_per_s": _round(stats["scene_updates_per_s"]),
        "viewer_messages_received": sum(result["viewer_messages"]),
        "cpu_count": os.cpu_count(),
    }


def _round(value: float | None) -> float | None:
    return None if value is None else round(float(value), 3)
