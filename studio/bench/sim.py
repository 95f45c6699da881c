"""`studio bench sim`: one full 260-step demonstrator episode, both eyes rendered every step.

``floor_s`` is the irreducible cost measured in the same process: the same number of bare
``mj_step`` calls plus the same number of renders; ``overhead_ratio = wall_s / floor_s`` is
what our stepping API, controller, sensing and demonstrator add on top.
"""

from __future__ import annotations

import time

import studio  # noqa: F401
import mujoco

from studio.control.calibration import hand_deflection_m
from studio.control.loop import ControlLoop
from studio.bench.recording import measure as measure_recording
from studio.sim import ImpedanceMode, World, WorldConfig
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator


def _episode_wall_s(world: World, seed: int) -> float:
    obs = world.reset(bed_height_cm=65.0)
    source = ScriptedDemonstrator(world, seed=seed)
    source.reset(obs)
    loop = ControlLoop(world, obs)
    t0 = time.perf_counter()
    for _ in range(EPISODE_STEPS):
        loop.step(source)
    return time.perf_counter() - t0


def _floor_s(world: World) -> float:
    m, d = world.model, world.data
    world.reset(bed_height_cm=65.0)
    cams = world.cameras
    physics_steps = int(round(EPISODE_STEPS * 0.05 / m.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(EPISODE_STEPS):
        mujoco.mj_step(m, d, physics_steps // EPISODE_STEPS)
        cams.render(d)
    return time.perf_counter() - t0


def run(seed: int = 0) -> dict:
    """Run the benchmark (``seed`` seeds the demonstrator); returns the figures of ``studio bench sim``."""
    world = World(WorldConfig(render=True))
    _episode_wall_s(world, seed)  # warm up caches, GL context, allocations
    walls, floors = [], []
    for _ in range(3):  # interleave, keep the best of each: the machine is shared
        walls.append(_episode_wall_s(world, seed))
        floors.append(_floor_s(world))
    wall_s, floor_s = min(walls), min(floors)
    cams = world.cameras
    t0 = time.perf_counter()
    for _ in range(200):
        cams.render_one(world.data, 0)
    render_ms = (time.perf_counter() - t0) / 200 * 1000
    headless = World(WorldConfig(render=False))
    result = {
        "steps": EPISODE_STEPS,
        "wall_s": round(wall_s, 4),
        "realtime_factor": round(EPISODE_STEPS * 0.05 / wall_s, 2),
        "floor_s": round(floor_s, 4),
        "overhead_ratio": round(wall_s / floor_s, 3),
        "render_ms_per_image": round(render_ms, 3),
        "compliance": {
            "soft_cm_at_3n": round(100 * hand_deflection_m(headless, "left", ImpedanceMode.SOFT, 3.0), 3),
            "hard_cm_at_8n": round(100 * hand_deflection_m(headless, "left", ImpedanceMode.HARD, 8.0), 3),
        },
    }
    result.update(measure_recording(seed=seed))
    return result
