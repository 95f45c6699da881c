"""Author ``reach_and_lift.bvh``: a scripted demonstration at 65 cm, written as a mocap take.

Run from the repository root: ``python studio/teleop/assets/make_reach_and_lift.py``.

The joint angles the scripted demonstrator commands are turned into the segment
orientations they imply (:func:`studio.teleop.retarget.joint_angles_to_segments`, mocap world:
y up, facing +z) and written as a BVH skeleton whose rest pose has the arms hanging down, so a
BVH viewer shows the robot's arm motion. Frame 0 and the first second are the robot's
initial pose: ``studio stream-bvh`` calibrates on frame 0.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from studio.sim.world import INITIAL_JOINT_ANGLES_RAD, World, WorldConfig
from studio.teleop.bvh import BvhJoint, format_bvh, matrix_to_euler_zxy_deg
from studio.teleop.retarget import default_retargeter, quat_to_matrix
from studio.teleop.scripted import CONTROL_PERIOD_S, EPISODE_STEPS, ScriptedDemonstrator

BED_HEIGHT_CM = 65.0
SEED = 0
FRAME_RATE_HZ = 30.0
HOLD_BEFORE_S = 1.0
HOLD_AFTER_S = 1.0

_ZXY = ("Zrotation", "Xrotation", "Yrotation")


def skeleton() -> tuple[BvhJoint, ...]:
    """Upper body in centimetres, y up, facing +z, arms hanging (the robot's proportions)."""
    joints: list[BvhJoint] = [
        BvhJoint("Hips", -1, (0.0, 90.0, 0.0), ("Xposition", "Yposition", "Zposition") + _ZXY),
        BvhJoint("Spine", 0, (0.0, 15.0, 0.0), _ZXY),
        BvhJoint("Neck", 1, (0.0, 12.0, 0.0), _ZXY),
        BvhJoint("Head", 2, (0.0, 12.0, 0.0), _ZXY, end_site=(0.0, 15.0, 0.0)),
    ]
    for side, sign in (("Left", 1.0), ("Right", -1.0)):  # the character's left is +x
        base = len(joints)
        joints += [
            BvhJoint(f"{side}Shoulder", 1, (sign * 5.0, 10.0, 0.0), _ZXY),
            BvhJoint(f"{side}Arm", base, (sign * 15.0, 0.0, 0.0), _ZXY),
            BvhJoint(f"{side}ForeArm", base + 1, (0.0, -38.0, 0.0), _ZXY),
            BvhJoint(f"{side}Hand", base + 2, (0.0, -36.0, 0.0), _ZXY, end_site=(0.0, -18.0, 0.0)),
        ]
    return tuple(joints)


def demonstration_angles() -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and the 14 commanded angles of one scripted episode, led by the initial pose."""
    world = World(WorldConfig(bed_height_cm=BED_HEIGHT_CM, render=False))
    obs = world.reset()
    demo = ScriptedDemonstrator(world, seed=SEED)
    demo.reset(obs)
    commanded = [INITIAL_JOINT_ANGLES_RAD.copy()]
    for _ in range(EPISODE_STEPS):
        cmd = demo.command(obs)
        commanded.append(cmd.as_array())
        obs = world.step(cmd)
    world.close()
    times = HOLD_BEFORE_S + CONTROL_PERIOD_S * np.arange(len(commanded))
    return np.concatenate([[0.0], times]), np.vstack([INITIAL_JOINT_ANGLES_RAD, commanded])


def motion_frames(times_s: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """Channel values per frame at FRAME_RATE_HZ for :func:`skeleton`."""
    retargeter = default_retargeter()
    joints = skeleton()
    index = {j.name: i for i, j in enumerate(joints)}
    offsets = np.cumsum([0] + [len(j.channels) for j in joints])
    end_s = times_s[-1] + HOLD_AFTER_S
    frame_times = np.arange(0.0, end_s + 1e-9, 1.0 / FRAME_RATE_HZ)
    q = np.column_stack([np.interp(frame_times, times_s, angles_rad[:, k]) for k in range(angles_rad.shape[1])])
    frames = np.zeros((len(frame_times), offsets[-1]))
    frames[:, 0:3] = joints[0].offset
    for row, q_row in enumerate(q):
        world = {s: quat_to_matrix(w) for s, w in retargeter.joint_angles_to_segments(q_row).items()}
        for side in ("Left", "Right"):
            local = {
                f"{side}Arm": world[f"{side}Arm"],
                f"{side}ForeArm": world[f"{side}Arm"].T @ world[f"{side}ForeArm"],
                f"{side}Hand": world[f"{side}ForeArm"].T @ world[f"{side}Hand"],
            }
            for name, rot in local.items():
                start = offsets[index[name]]
                frames[row, start:start + 3] = matrix_to_euler_zxy_deg(rot)
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("reach_and_lift.bvh"))
    args = parser.parse_args()
    times_s, angles_rad = demonstration_angles()
    frames = motion_frames(times_s, angles_rad)
    args.out.write_text(format_bvh(skeleton(), 1.0 / FRAME_RATE_HZ, frames, decimals=3))
    print(f"wrote {args.out}: {len(frames)} frames at {FRAME_RATE_HZ:g} Hz ({len(frames) / FRAME_RATE_HZ:.1f} s)")


if __name__ == "__main__":
    main()
