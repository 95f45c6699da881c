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


def _episode_s(world: World, seed: int, library: EpisodeLibrary | None) -> tuple[float, int]:
    observation = world.reset(bed_height_cm=65.0)
    source = ScriptedDemonstrator(world, seed=seed)
    source.reset(observation)
    loop = ControlLoop(world, observation)
    recorder = None
    start = time.perf_counter()
    if library is not None:
        recorder = library.new_recording(bed_height_cm=65.0, source=source.name, seed=seed)
        loop.sink = recorder
    while not source.done(loop.observation):
        loop.step(source)
    size = 0
    if recorder is not None:
        recorder.close()
        size = recorder.path.stat().st_size
    return time.perf_counter() - start, size


def measure(seed: int = 0, repeats: int = 2) -> dict:
    """Time a 260-step demonstrator episode with and without recording.

    Each variant runs ``repeats`` times, interleaved, and the fastest run of each counts
    (the machine is shared; the minimum is the least disturbed).

    Returns:
        ``{"record_overhead_ratio": float, "episode_bytes": int, "episode_steps": 260,
        "episode_s_unrecorded": float, "episode_s_recorded": float}``
    """
    world = World(WorldConfig(bed_height_cm=65.0))
    plain, recorded, size = [], [], 0
    try:
        with tempfile.TemporaryDirectory(prefix="studio-bench-") as tmp, EpisodeLibrary(tmp) as library:
            _episode_s(world, seed, None)  # warm-up: renderer, IK, caches
            for _ in range(repeats):
                plain.append(_episode_s(world, seed, None)[0])
                seconds, size = _episode_s(world, seed, library)
                recorded.append(seconds)
    finally:
        world.close()
    return {
        "record_overhead_ratio": round(min(recorded) / min(plain), 4),
        "episode_bytes": size,
        "episode_steps": EPISODE_STEPS,
        "episode_s_unrecorded": round(min(plain), 4),
        "episode_s_recorded": round(min(recorded), 4),
    }
