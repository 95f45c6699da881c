"""Skeletons: which joint of a mocap skeleton is which pose-stream segment.

Real skeletons name their joints in several conventions. The same word means different
bones in different ones (``LeftShoulder`` is the collarbone for Perception Neuron and Mixamo,
the upper arm for CMU / mocap-bank files), so names alone do not decide: a profile is chosen
by how many arm chains it explains *in the hierarchy* — its upper-arm joint must have its
forearm joint below it, and the forearm its hand. Built-in profiles:

* ``axis`` — Perception Neuron / Axis, Mixamo (``mixamorig:`` or any ``prefix:``), cgspeed's
  CMU conversions: ``LeftArm``, ``LeftForeArm``, ``LeftHand`` (``LeftShoulder`` = collarbone).
* ``mocap_bank`` — CMU / mocap-bank style: ``LeftCollar``, ``LeftShoulder`` = upper arm,
  ``LeftElbow``, ``LeftWrist``.
* ``unity`` — Unity / Blender / Unreal / Source: ``UpperArm_L``, ``LowerArm_L``, ``Hand_L``,
  ``upperarm_l``, ``l_upperarm``, ``LeftUpperArm``, ``upper_arm.L``, ``forearm.L``.
* ``daz`` — DAZ / Poser: ``lShldr``, ``lForeArm``, ``lHand``.

Names are compared by their words: a ``prefix:`` is dropped, then the name is split at
``_ . - space`` and camelCase, lower-cased; a leading or trailing ``left``/``l``/``right``/``r``
is the side. The torso segment (:data:`TORSO_SEGMENT`) is the deepest joint both upper arms
hang from whose name says spine, chest, torso, abdomen, back, hips or pelvis.

An explicit map (``--map JOINT=SEGMENT``, or ``segment_map`` in the calibrate message)
overrides what a profile says.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from studio.teleop.exceptions import SkeletonError
from studio.teleop.retarget import SEGMENTS, TORSO_SEGMENT

#: every segment a stream may carry: the six arm segments and the torso
STREAM_SEGMENTS: tuple[str, ...] = (*SEGMENTS, TORSO_SEGMENT)

_ROLES = ("upper", "fore", "hand")
_ROLE_SEGMENT = {("left", "upper"): "LeftArm", ("left", "fore"): "LeftForeArm", ("left", "hand"): "LeftHand",
                 ("right", "upper"): "RightArm", ("right", "fore"): "RightForeArm", ("right", "hand"): "RightHand"}
_SIDE_WORDS = {"left": "left", "l": "left", "right": "right", "r": "right"}
_JUNK_WORDS = {"mixamorig", "bip", "bip01", "bip001", "valvebiped", "def", "ctrl", "bone", "jnt", "joint"}
_TORSO_WORDS = ("upperchest", "chest", "torso", "spine", "abdomen", "back", "hips", "hip", "pelvis")
# a chain's forearm may sit a twist bone or two below its upper arm
_MAX_CHAIN_DEPTH = 3


@dataclass(frozen=True)
class SkeletonProfile:
    """A naming convention: the words (side removed) of each arm joint.

    Attributes:
        name: Short id (``axis``, ``mocap_bank``, ``unity``, ``daz``).
        description: Who names their joints this way.
        upper, fore, hand: Joined words of the upper-arm, forearm and hand joints.
    """

    name: str
    description: str
    upper: tuple[str, ...]
    fore: tuple[str, ...]
    hand: tuple[str, ...]

    def role(self, base: str) -> str | None:
        for role in _ROLES:
            if base in getattr(self, role):
                return role
        return None


PROFILES: tuple[SkeletonProfile, ...] = (
    SkeletonProfile("axis", "Perception Neuron / Axis, Mixamo, cgspeed CMU (LeftArm, LeftForeArm, LeftHand)",
                    upper=("arm",), fore=("forearm",), hand=("hand",)),
    SkeletonProfile("mocap_bank", "CMU / mocap-bank (LeftCollar, LeftShoulder = upper arm, LeftElbow, LeftWrist)",
                    upper=("shoulder",), fore=("elbow",), hand=("wrist",)),
    SkeletonProfile("unity", "Unity / Blender / Unreal (UpperArm_L, LowerArm_L, Hand_L, upperarm_l, l_upperarm)",
                    upper=("upperarm",), fore=("lowerarm", "forearm"), hand=("hand",)),
    SkeletonProfile("daz", "DAZ / Poser (lShldr, lForeArm, lHand)",
                    upper=("shldr", "shldrbend"), fore=("forearm", "forearmbend"), hand=("hand",)),
)
PROFILE_NAMES: tuple[str, ...] = tuple(p.name for p in PROFILES)


def name_words(name: str) -> list[str]:
    """``mixamorig:LeftForeArm`` -> ``['left', 'fore', 'arm']``; ``upper_arm.L`` -> ``['upper', 'arm', 'l']``."""
    bare = re.split(r"[:|]", name)[-1]
    words: list[str] = []
    for part in re.split(r"[\s_.\-]+", bare):
        words += re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", part)
    words = [w.lower() for w in words if w]
    while words and (words[0] in _JUNK_WORDS or words[0].isdigit()):
        words.pop(0)
    return words


def side_and_base(name: str) -> tuple[str | None, str]:
    """The side (``left``/``right``/None) a joint name says, and the rest of its words joined."""
    words = name_words(name)
    side = None
    if len(words) > 1 and words[0] in _SIDE_WORDS:
        side = _SIDE_WORDS[words.pop(0)]
    elif len(words) > 1 and words[-1] in _SIDE_WORDS:
        side = _SIDE_WORDS[words.pop()]
    return side, "".join(words)


def _torso_rank(base: str) -> int | None:
    """Higher for joints nearer the shoulders (chest > spine3 > spine > hips); None: not a torso joint."""
    for rank, word in enumerate(reversed(_TORSO_WORDS)):
        if base.startswith(word) and (base == word or base[len(word):].isdigit()):
            digits = base[len(word):]
            return rank * 100 + (int(digits) if digits else 0)
    return None


@dataclass(frozen=True)
class SkeletonMapping:
    """Which joint is which segment.

    Attributes:
        joints: Segment -> joint name, for the segments found.
        profile: The built-in profile that matched (None: explicit map only, or canonical names).
        explicit: The ``JOINT=SEGMENT`` pairs given by the user.
    """

    joints: Mapping[str, str]
    profile: str | None = None
    explicit: Mapping[str, str] = field(default_factory=dict)

    @property
    def segments(self) -> tuple[str, ...]:
        return tuple(s for s in STREAM_SEGMENTS if s in self.joints)

    @property
    def by_joint(self) -> dict[str, str]:
        """Joint name -> segment."""
        return {j: s for s, j in self.joints.items()}


def check_explicit_map(explicit: Mapping[str, str]) -> dict[str, str]:
    """Validate ``JOINT -> SEGMENT`` pairs: known segments, one joint per segment.

    Raises:
        SkeletonError: A segment that is not one of :data:`STREAM_SEGMENTS`, or given twice.
    """
    seen: dict[str, str] = {}
    for joint, segment in explicit.items():
        if segment not in STREAM_SEGMENTS:
            raise SkeletonError(f"cannot map {joint!r} to {segment!r}: expected one of {', '.join(STREAM_SEGMENTS)}")
        if segment in seen:
            raise SkeletonError(f"both {seen[segment]!r} and {joint!r} are mapped to {segment}; map one joint each")
        seen[segment] = joint
    return dict(explicit)


def parse_map_option(items: Iterable[str]) -> dict[str, str]:
    """``["UpperArm_L=LeftArm", ...]`` (the ``--map`` option) -> ``{"UpperArm_L": "LeftArm"}``.

    Raises:
        SkeletonError: An item without ``=``, or an unknown segment.
    """
    out: dict[str, str] = {}
    for item in items:
        joint, sep, segment = item.partition("=")
        if not sep or not joint.strip() or not segment.strip():
            raise SkeletonError(f"--map expects JOINT=SEGMENT (e.g. UpperArm_L=LeftArm), got {item!r}")
        out[joint.strip()] = segment.strip()
    return check_explicit_map(out)


def map_hierarchy(names: Sequence[str], parents: Sequence[int],
                  explicit: Mapping[str, str] | None = None) -> SkeletonMapping:
    """Map a hierarchy's joints to segments: canonical names, the best profile, then ``explicit``.

    Args:
        names: Joint names, parents before children.
        parents: Index of each joint's parent, -1 for the root.
        explicit: ``JOINT -> SEGMENT`` overrides.

    Raises:
        SkeletonError: ``explicit`` names a joint the hierarchy lacks, or an unknown segment.
    """
    explicit = check_explicit_map(explicit or {})
    missing = [j for j in explicit if j not in names]
    if missing:
        raise SkeletonError(f"--map names joint {missing[0]!r}, which the file does not have; its joints: "
                            f"{', '.join(names)}")

    def ancestors(i: int) -> list[int]:
        out = []
        while parents[i] >= 0:
            i = parents[i]
            out.append(i)
        return out

    def below(child: int, parent: int) -> bool:
        return parent in ancestors(child)[:_MAX_CHAIN_DEPTH]

    parsed = [side_and_base(n) for n in names]
    best: tuple[int, SkeletonProfile | None, dict[str, int]] = (0, None, {})
    for profile in PROFILES:
        found: dict[str, int] = {}
        score = 0
        for side in ("left", "right"):
            def candidates(role: str, side: str = side) -> list[int]:
                return [i for i, (s, b) in enumerate(parsed) if s == side and profile.role(b) == role]
            uppers, fores, hands = candidates("upper"), candidates("fore"), candidates("hand")
            chains = [(u, next((f for f in fores if below(f, u)), None)) for u in uppers]
            chains.sort(key=lambda c: (c[1] is None, len(ancestors(c[0]))))
            if chains:
                upper, fore = chains[0]
                found[_ROLE_SEGMENT[side, "upper"]] = upper
                score += 1
                if fore is not None:
                    found[_ROLE_SEGMENT[side, "fore"]] = fore
                    score += 1
                    hand = next((h for h in hands if below(h, fore)), None)
                    if hand is not None:
                        found[_ROLE_SEGMENT[side, "hand"]] = hand
                        score += 1
            elif fores:  # a file with forearms and hands only
                found[_ROLE_SEGMENT[side, "fore"]] = fores[0]
                score += 1
                hand = next((h for h in hands if below(h, fores[0])), None)
                if hand is not None:
                    found[_ROLE_SEGMENT[side, "hand"]] = hand
                    score += 1
        if score > best[0]:
            best = (score, profile, found)
    _, profile, found = best
    joints = {s: names[i] for s, i in found.items()}
    # canonical names win over a profile's reading of another joint
    for name in names:
        if name.rsplit(":", 1)[-1] in SEGMENTS and name.rsplit(":", 1)[-1] not in joints:
            joints[name.rsplit(":", 1)[-1]] = name
    if "LeftArm" in joints and "RightArm" in joints:
        index = {n: i for i, n in enumerate(names)}
        left = ancestors(index[joints["LeftArm"]])
        right = set(ancestors(index[joints["RightArm"]]))
        common = [i for i in left if i in right]  # deepest first
        torso = next((i for i in common if _torso_rank(parsed[i][1]) is not None and parsed[i][0] is None), None)
        if torso is not None:
            joints[TORSO_SEGMENT] = names[torso]
    for joint, segment in explicit.items():
        joints = {s: j for s, j in joints.items() if j != joint}
        joints[segment] = joint
    return SkeletonMapping(joints=joints, profile=profile.name if profile else None, explicit=explicit)


def map_stream_names(names: Iterable[str], explicit: Mapping[str, str] | None = None) -> dict[str, str]:
    """Map the segment names a live stream sends (no hierarchy) -> segments.

    Canonical names (:data:`STREAM_SEGMENTS`) are themselves; then the profile whose words
    explain most names (``LeftShoulder`` stays ambiguous here: it counts as the upper arm only
    for a stream that also sends ``LeftElbow``); the torso is the name nearest the shoulders;
    ``explicit`` overrides all. Names that map to nothing are left out.
    """
    names = list(dict.fromkeys(names))
    explicit = dict(explicit or {})
    out: dict[str, str] = {}
    parsed = {n: side_and_base(n) for n in names}
    best: tuple[int, dict[str, str]] = (0, {})
    for profile in PROFILES:
        found: dict[str, str] = {}
        for name, (side, base) in parsed.items():
            role = profile.role(base) if side else None
            if role is not None and _ROLE_SEGMENT[side, role] not in found.values():
                found[name] = _ROLE_SEGMENT[side, role]
        # the upper arm alone does not tell mocap_bank's LeftShoulder from Axis' collarbone
        if profile.name == "mocap_bank" and not any(s.endswith("ForeArm") for s in found.values()):
            found = {}
        if len(found) > best[0]:
            best = (len(found), found)
    out.update(best[1])
    torso = [(r, n) for n, (side, base) in parsed.items() if side is None and (r := _torso_rank(base)) is not None]
    if torso:
        out[max(torso)[1]] = TORSO_SEGMENT
    for name in names:
        if name in STREAM_SEGMENTS:
            out = {n: s for n, s in out.items() if s != name}
            out[name] = name
    for joint, segment in explicit.items():
        out = {n: s for n, s in out.items() if s != segment and n != joint}
        out[joint] = segment
    return out
