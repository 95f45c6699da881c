"""BVH motion files as pose streams: parse, world orientations of the six segments, messages, writing.

A BVH file is read in its own frame, which the pose stream takes as the mocap world: y up,
the character facing +z, its left +x (the convention of Perception Neuron, Mixamo and most
BVH exporters). Any rotation channel order is honoured (``Zrotation Xrotation Yrotation``
means ``R = Rz · Rx · Ry``, angles in degrees); position channels are read and ignored.
Which joint is which segment is decided by :mod:`studio.teleop.skeleton` (built-in profiles
for Perception Neuron / Axis, Mixamo, CMU / mocap-bank, Unity / Blender naming, detected from
the hierarchy, or an explicit ``JOINT=SEGMENT`` map); the joint both upper arms hang from
becomes the torso segment ``Spine``. A segment's orientation is its joint's world rotation,
the product of the rotations from the root down. Offsets (the rest pose) matter only to a
``measured`` calibration, which takes the bone directions from them.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from studio.teleop.exceptions import BvhError, SkeletonError
from studio.teleop.pose_stream import PoseFrame
from studio.teleop.retarget import SEGMENTS, TORSO_SEGMENT, axis_rotation, matrix_to_quat
from studio.teleop.skeleton import SkeletonMapping, map_hierarchy

_ROTATION_AXES = {"xrotation": 0, "yrotation": 1, "zrotation": 2}
_POSITION_CHANNELS = {"xposition", "yposition", "zposition"}
_CANONICAL_CHANNEL = {"xrotation": "Xrotation", "yrotation": "Yrotation", "zrotation": "Zrotation",
                      "xposition": "Xposition", "yposition": "Yposition", "zposition": "Zposition"}


@dataclass(frozen=True)
class BvhJoint:
    """One joint of the hierarchy.

    Attributes:
        name: As written in the file.
        parent: Index of the parent joint, -1 for the root.
        offset: Position in the parent's frame (file units).
        channels: Channel names in file order, e.g. ``("Zrotation", "Xrotation", "Yrotation")``.
        end_site: Offset of the joint's End Site, if it has one.
    """

    name: str
    parent: int
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    end_site: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class BvhMotion:
    """A parsed BVH file.

    Attributes:
        joints: The hierarchy, parents before children.
        frame_time_s: Seconds per frame.
        frames: Channel values, shape (frames, channels), file order and units (degrees).
    """

    joints: tuple[BvhJoint, ...]
    frame_time_s: float
    frames: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def frame_rate_hz(self) -> float:
        return 1.0 / self.frame_time_s

    @property
    def duration_s(self) -> float:
        return self.n_frames * self.frame_time_s

    def mapping(self, explicit: dict[str, str] | None = None) -> SkeletonMapping:
        """Which joint is which segment (:func:`studio.teleop.skeleton.map_hierarchy`).

        Raises:
            BvhError: ``explicit`` names a joint the file lacks or an unknown segment.
        """
        try:
            return map_hierarchy([j.name for j in self.joints], [j.parent for j in self.joints], explicit)
        except SkeletonError as exc:
            raise BvhError(str(exc)) from None

    def require_arms(self, mapping: SkeletonMapping) -> None:
        """Refuse a mapping that drives no arm segment, listing the file's joints.

        Raises:
            BvhError: None of the joints maps to an arm segment.
        """
        if not any(s in SEGMENTS for s in mapping.segments):
            raise BvhError(f"none of the joints maps to a pose-stream segment ({', '.join(SEGMENTS)}); "
                           f"the file's joints: {', '.join(j.name for j in self.joints)}. Map them with "
                           "--map JOINT=SEGMENT (e.g. --map UpperArm_L=LeftArm)")

    @property
    def segments(self) -> tuple[str, ...]:
        """The pose-stream segments this file has (by the detected mapping), in :data:`STREAM_SEGMENTS` order."""
        return self.mapping().segments

    def world_rotations(self) -> list[np.ndarray]:
        """Per joint, its world rotation in every frame, shape (frames, 3, 3)."""
        column = 0
        out: list[np.ndarray] = []
        for joint in self.joints:
            local = np.broadcast_to(np.eye(3), (self.n_frames, 3, 3)).copy()
            for name in joint.channels:
                axis = _ROTATION_AXES.get(name.lower())
                if axis is not None:
                    local = local @ axis_rotation(np.eye(3)[axis], np.radians(self.frames[:, column]))
                column += 1
            out.append(local if joint.parent < 0 else out[joint.parent] @ local)
        return out

    def facing_correction(self, frame: int, mapping: SkeletonMapping | None = None) -> np.ndarray:
        """The turn about y (3x3) that makes the body face +z at ``frame``, as calibration wants.

        The body's heading is its torso joint's (else the root's) rest +z axis, turned by the
        joint's world rotation and laid flat; a body lying or facing straight up or down keeps
        its heading (identity).
        """
        mapping = mapping or self.mapping()
        index = {j.name: i for i, j in enumerate(self.joints)}
        body = index.get(mapping.joints.get(TORSO_SEGMENT, ""), 0)
        forward = self.world_rotations()[body][frame] @ np.array([0.0, 0.0, 1.0])
        if np.hypot(forward[0], forward[2]) < 0.2:
            return np.eye(3)
        heading_rad = np.arctan2(forward[0], forward[2])  # from +z toward +x
        return axis_rotation(np.array([0.0, 1.0, 0.0]), -heading_rad)

    def segment_orientations_wxyz(self, mapping: SkeletonMapping | None = None,
                                  facing: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """World orientation of each segment the file has, shape (frames, 4), ``[w, x, y, z]``.

        Args:
            mapping: Which joint is which segment (default: detected).
            facing: A world rotation applied to every frame (:meth:`facing_correction`).
        """
        mapping = mapping or self.mapping()
        rotations = self.world_rotations()
        index = {j.name: i for i, j in enumerate(self.joints)}
        turn = np.eye(3) if facing is None else np.asarray(facing)
        return {s: matrix_to_quat(turn @ rotations[index[mapping.joints[s]]]) for s in mapping.segments}

    def joint_positions(self, frame: int) -> np.ndarray:
        """Every joint's position at one frame (file units, root at the origin), shape (joints, 3)."""
        rotations = [r[frame] for r in self.world_rotations()]
        out = np.zeros((len(self.joints), 3))
        for i, joint in enumerate(self.joints):
            if joint.parent >= 0:
                out[i] = out[joint.parent] + rotations[joint.parent] @ np.asarray(joint.offset)
        return out

    def bone_directions(self, frame: int, mapping: SkeletonMapping | None = None,
                        facing: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Unit direction, at one frame, of each arm segment's bone: the upper arm from its joint to
        the forearm's, the forearm to the hand's (for a ``measured`` calibration).

        Segments whose next joint is not mapped are left out.
        """
        mapping = mapping or self.mapping()
        pos = self.joint_positions(frame)
        index = {j.name: i for i, j in enumerate(self.joints)}
        out: dict[str, np.ndarray] = {}
        for side in ("Left", "Right"):
            for segment, child in ((f"{side}Arm", f"{side}ForeArm"), (f"{side}ForeArm", f"{side}Hand")):
                if segment in mapping.joints and child in mapping.joints:
                    bone = pos[index[mapping.joints[child]]] - pos[index[mapping.joints[segment]]]
                    if np.linalg.norm(bone) > 1e-9:
                        out[segment] = (np.eye(3) if facing is None else facing) @ bone / np.linalg.norm(bone)
        return out

    def pose_frames(self, loop: bool = False, start_seq: int = 0, mapping: SkeletonMapping | None = None,
                    facing: np.ndarray | None = None) -> Iterator[PoseFrame]:
        """One pose-stream frame per BVH frame; ``t`` is the frame's time in the file (continuing across loops).

        Args:
            loop: Start over at the end, forever.
            start_seq: The first frame's ``seq``.
            mapping: Which joint is which segment (default: detected).
            facing: A world rotation applied to every frame (:meth:`facing_correction`).
        """
        mapping = mapping or self.mapping()
        self.require_arms(mapping)
        orientations = self.segment_orientations_wxyz(mapping, facing)
        per_frame = [{s: tuple(float(v) for v in q[i]) for s, q in orientations.items()} for i in range(self.n_frames)]
        seq, lap = start_seq, 0
        while True:
            for i, segments in enumerate(per_frame):
                yield PoseFrame(t=(lap * self.n_frames + i) * self.frame_time_s, seq=seq, segments=segments)
                seq += 1
            lap += 1
            if not loop:
                return


# ------------------------------------------------------------------ reading
def _number(token: str, where: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise BvhError(f"{where}: expected a number, got {token!r}") from None
    if not np.isfinite(value):
        raise BvhError(f"{where}: expected a finite number, got {token!r}")
    return value


def parse_bvh(text: str, source: str = "<bvh>") -> BvhMotion:
    """Parse BVH text (HIERARCHY + MOTION).

    Args:
        text: The file's contents.
        source: Name for error messages (the path).

    Raises:
        BvhError: On any structural problem, with the file name and what was expected.
    """
    split = re.search(r"^\s*MOTION\s*$", text, flags=re.MULTILINE)
    if not text.lstrip().upper().startswith("HIERARCHY"):
        raise BvhError(f"{source}: not a BVH file (expected it to start with HIERARCHY)")
    if split is None:
        raise BvhError(f"{source}: no MOTION section")
    tokens = re.findall(r"[{}]|[^\s{}]+", text[:split.start()])[1:]
    joints: list[BvhJoint] = []
    pos = 0

    def take(expected: str | None = None) -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise BvhError(f"{source}: hierarchy ends early" + (f" (expected {expected!r})" if expected else ""))
        token = tokens[pos]
        pos += 1
        if expected is not None and token.upper() != expected.upper():
            raise BvhError(f"{source}: expected {expected!r} in the hierarchy, got {token!r}")
        return token

    def offset(where: str) -> tuple[float, float, float]:
        take("OFFSET")
        return tuple(_number(take(), f"{source}: OFFSET of {where}") for _ in range(3))  # type: ignore[return-value]

    def joint(parent: int) -> None:
        name = take()
        take("{")
        off = offset(name)
        take("CHANNELS")
        count_token = take()
        if not count_token.isdigit():
            raise BvhError(f"{source}: CHANNELS of {name}: expected a count, got {count_token!r}")
        channels = []
        for _ in range(int(count_token)):
            channel = take()
            canonical = _CANONICAL_CHANNEL.get(channel.lower())
            if canonical is None:
                raise BvhError(f"{source}: joint {name}: unknown channel {channel!r}; expected X/Y/Z rotation "
                               "or position")
            channels.append(canonical)
        index = len(joints)
        joints.append(BvhJoint(name=name, parent=parent, offset=off, channels=tuple(channels)))
        while True:
            token = take()
            upper = token.upper()
            if upper == "}":
                return
            if upper == "JOINT":
                joint(index)
            elif upper == "END":
                take("Site")
                take("{")
                site = offset(f"{name}'s End Site")
                take("}")
                joints[index] = BvhJoint(name=name, parent=parent, offset=off, channels=tuple(channels), end_site=site)
            else:
                raise BvhError(f"{source}: in joint {name}: expected JOINT, End Site or '}}', got {token!r}")

    take("ROOT")
    joint(-1)
    if pos != len(tokens):
        raise BvhError(f"{source}: unexpected {tokens[pos]!r} after the root joint")

    motion = text[split.end():]
    frames_match = re.match(r"\s*Frames:\s*(\S+)\s*Frame\s+Time:\s*(\S+)", motion, flags=re.IGNORECASE)
    if frames_match is None:
        raise BvhError(f"{source}: MOTION must start with 'Frames: N' and 'Frame Time: SECONDS'")
    n_token, dt_token = frames_match.groups()
    if not n_token.isdigit() or int(n_token) < 1:
        raise BvhError(f"{source}: Frames: expected a positive frame count, got {n_token!r}")
    frame_time_s = _number(dt_token, f"{source}: Frame Time")
    if frame_time_s <= 0:
        raise BvhError(f"{source}: Frame Time must be positive seconds, got {dt_token}")
    n_frames, n_channels = int(n_token), sum(len(j.channels) for j in joints)
    values = motion[frames_match.end():].split()
    if len(values) != n_frames * n_channels:
        raise BvhError(f"{source}: expected {n_frames} frames x {n_channels} channels = {n_frames * n_channels} "
                       f"values, got {len(values)}")
    try:
        data = np.array(values, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        bad = next(v for v in values if not _is_float(v))
        raise BvhError(f"{source}: motion data: expected numbers, got {bad!r}") from None
    if not np.all(np.isfinite(data)):
        raise BvhError(f"{source}: motion data holds NaN or infinite values")
    return BvhMotion(joints=tuple(joints), frame_time_s=frame_time_s, frames=data)


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def load_bvh(path: str | Path) -> BvhMotion:
    """Read and parse a BVH file.

    Raises:
        BvhError: If it cannot be read or parsed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BvhError(f"cannot read {path}: {exc.strerror or exc}") from None
    return parse_bvh(text, source=str(path))


def shipped_bvh_path(name: str = "reach_and_lift") -> Path:
    """Path of a BVH shipped with the package (``studio/teleop/assets/<name>.bvh``)."""
    return Path(str(resources.files("studio.teleop").joinpath(f"assets/{name}.bvh")))


# ------------------------------------------------------------------ writing
def matrix_to_euler_zxy_deg(rot: np.ndarray) -> np.ndarray:
    """Angles (z, x, y) in degrees with ``rot = Rz(z) · Rx(x) · Ry(y)``, for (..., 3, 3) matrices."""
    r = np.asarray(rot, dtype=np.float64)
    x = np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
    y = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    z = np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    return np.degrees(np.stack([z, x, y], axis=-1))


def format_bvh(joints: Sequence[BvhJoint], frame_time_s: float, frames: np.ndarray, decimals: int = 4) -> str:
    """BVH text for a hierarchy (parents before children) and its channel values (frames, channels)."""
    children: dict[int, list[int]] = {}
    for i, j in enumerate(joints):
        children.setdefault(j.parent, []).append(i)
    if children.get(-1, []) != [0]:
        raise BvhError("a BVH hierarchy needs exactly one root, the first joint")
    lines = ["HIERARCHY"]

    def vec(v: Sequence[float]) -> str:
        return " ".join(f"{c:.{decimals}f}" for c in v)

    def emit(i: int, depth: int) -> None:
        j, pad = joints[i], "  " * depth
        lines.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {vec(j.offset)}")
        lines.append(f"{pad}  CHANNELS {len(j.channels)} {' '.join(j.channels)}".rstrip())
        for child in children.get(i, []):
            emit(child, depth + 1)
        if j.end_site is not None:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {vec(j.end_site)}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    frames = np.asarray(frames, dtype=np.float64)
    lines += ["MOTION", f"Frames: {frames.shape[0]}", f"Frame Time: {frame_time_s:.10g}"]
    lines += [" ".join(f"{v:.{decimals}f}" for v in row) for row in frames]
    return "\n".join(lines) + "\n"
