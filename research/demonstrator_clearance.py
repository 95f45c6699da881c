"""How close the scripted demonstrator's left hand comes to the mannequin, per phase.

    python -m research.demonstrator_clearance [--trials 20] [--json]

Drives the scripted demonstrator through the world (mannequin displaced as in `studio demo`)
at bed heights spread over 56-71 cm and prints, per body (upper back, head, neck, mattress),
the smallest distance from the left palm/fingers in the descent beside the neck and
slide under it (step 40 to the lift's start) and in the lift — the margins a policy that
imitates to about a centimetre has. Figures in docs/world.md and docs/research/demonstrator.md.
"""
from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from studio.sim.world import MannequinPlacement, World, WorldConfig  # noqa: E402
from studio.teleop.scripted import CONTROL_PERIOD_S, ScriptedDemonstrator  # noqa: E402

BODIES = ("torso", "head", "neck", "mattress")


def measure(trials: int) -> dict:
    world = World(WorldConfig(render=False))
    m, d = world.model, world.data
    hand = [m.geom(n).id for n in ("left_palm", "left_fingers")]
    others = {b: m.geom(b).id for b in BODIES}
    phases = {p: {b: [] for b in BODIES} for p in ("reach", "lift")}
    for k, height_cm in enumerate(np.linspace(56.0, 71.0, trials)):
        obs = world.reset(bed_height_cm=float(height_cm), placement=MannequinPlacement.sample(200 + k))
        demo = ScriptedDemonstrator(world, seed=200 + k)
        demo.reset(obs)
        closest = {p: {b: 1.0 for b in BODIES} for p in phases}
        for step in range(int(demo.plan.t_lift_end / CONTROL_PERIOD_S)):
            obs = world.step(demo.command(obs))
            if step < 40:
                continue
            phase = "lift" if step * CONTROL_PERIOD_S >= demo.plan.t_lift_start else "reach"
            for b, g2 in others.items():
                gap = min(mujoco.mj_geomDistance(m, d, g, g2, 0.2, None) for g in hand)
                closest[phase][b] = min(closest[phase][b], gap)
        for p in phases:
            for b in BODIES:
                phases[p][b].append(closest[p][b])
    return {p: {b: {"min_cm": round(100 * min(v), 2), "median_cm": round(100 * float(np.median(v)), 2)}
                for b, v in bs.items()} for p, bs in phases.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result = measure(args.trials)
    if args.json:
        print(json.dumps(result))
        return
    for phase, bodies in result.items():
        print(phase + ": " + ", ".join(f"{b} {v['min_cm']} (median {v['median_cm']}) cm" for b, v in bodies.items()))


if __name__ == "__main__":
    main()
