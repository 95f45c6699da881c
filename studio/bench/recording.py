"""What recording costs: one demonstrator episode recorded vs. not, in the same process.

``studio bench sim --json`` reports ``record_overhead_ratio`` (recorded / unrecorded wall
time; target <= 1.15) and ``episode_bytes`` (size of the 260-step episode file).
"""

from __future__ import annotations

import tempfile
import time

from studio.control.loop import ControlLoop
from studio.episodes.library import EpisodeLibrary
from studio.sim.world import World, WorldConfig
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator


def _episode_s(world: World, seed: int, library: EpisodeLibrary | None) -> tuple[float, float, int]:
    """Wall and CPU seconds (this process, all threads) of one episode, and the file's size."""
    observation = world.reset(bed_height_cm=65.0)
    source = ScriptedDemonstrator(world, seed=seed)
    source.reset(observation)
    loop = ControlLoop(world, observation)
    recorder = None
    start, start_cpu = time.perf_counter(), time.process_time()
    if library is not None:
        recorder = library.new_recording(bed_height_cm=65.0, source=source.name, seed=seed)
        loop.sink = recorder
    while not source.done(loop.observation):
        loop.step(source)
    size = 0
    if recorder is not None:
        recorder.close()
        size = recorder.path.stat().st_size
    return time.perf_counter() - start, time.process_time() - start_cpu, size


def measure(seed: int = 0, repeats: int = 3) -> dict:
    """Time a 260-step demonstrator episode with and without recording.

    Each variant runs ``repeats`` times, interleaved, and the fastest run of each counts
    (the machine may be shared; the minimum is the least disturbed). CPU time is reported
    beside wall time because it is far less sensitive to other processes.

    Returns:
        ``{"record_overhead_ratio": wall recorded / unrecorded, "record_overhead_ratio_cpu": ..,
        "episode_bytes": int, "episode_steps": 260, "episode_s_unrecorded": .., "episode_s_recorded": ..}``
    """
    world = World(WorldConfig(bed_height_cm=65.0))
    plain: list[tuple[float, float]] = []
    recorded: list[tuple[float, float]] = []
    size = 0
    try:
        with tempfile.TemporaryDirectory(prefix="studio-bench-") as tmp, EpisodeLibrary(tmp) as library:
            _episode_s(world, seed, None)  # warm-up: renderer, IK, caches
            for _ in range(repeats):
                plain.append(_episode_s(world, seed, None)[:2])
                wall_s, cpu_s, size = _episode_s(world, seed, library)
                recorded.append((wall_s, cpu_s))
    finally:
        world.close()
    wall_plain, wall_recorded = min(w for w, _ in plain), min(w for w, _ in recorded)
    return {
        "record_overhead_ratio": round(wall_recorded / wall_plain, 4),
        "record_overhead_ratio_cpu": round(min(c for _, c in recorded) / min(c for _, c in plain), 4),
        "episode_bytes": size,
        "episode_steps": EPISODE_STEPS,
        "episode_s_unrecorded": round(wall_plain, 4),
        "episode_s_recorded": round(wall_recorded, 4),
    }
