"""Skeleton profiles: which joint of a BVH (or a live stream's names) is which pose-stream segment."""

from __future__ import annotations

import numpy as np
import pytest

from studio.commands.main import main as studio_main
from studio.teleop.bvh import BvhError, BvhJoint, format_bvh, parse_bvh
from studio.teleop.exceptions import SkeletonError
from studio.teleop.skeleton import map_stream_names, name_words, parse_map_option, side_and_base

ZXY = ("Zrotation", "Xrotation", "Yrotation")
SIX = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")


def skeleton(spine: list[str], arm: dict[str, list[str]], channels=ZXY, extra: tuple[str, ...] = ()) -> tuple:
    """A BVH hierarchy: a spine chain, then per side the arm chain (collar .. hand), fingers ``extra``.

    The spine's first joint is the root (6 channels); the arms branch from its last joint.
    """
    joints = [BvhJoint(spine[0], -1, (0.0, 90.0, 0.0), SIX)]
    for name in spine[1:]:
        joints.append(BvhJoint(name, len(joints) - 1, (0.0, 10.0, 0.0), channels))
    chest = len(joints) - 1
    joints.append(BvhJoint("Neck", chest, (0.0, 12.0, 0.0), channels, end_site=(0.0, 10.0, 0.0)))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        parent = chest
        for k, name in enumerate(arm[side]):
            offset = (sign * 15.0, 0.0, 0.0) if k < 2 else (sign * 30.0, 0.0, 0.0)
            joints.append(BvhJoint(name, parent, offset, channels))
            parent = len(joints) - 1
        for finger in extra:
            joints.append(BvhJoint(finger.format(side=side.capitalize()), parent, (sign * 8.0, 0.0, 0.0), channels,
                                   end_site=(sign * 3.0, 0.0, 0.0)))
    return tuple(joints)


def motion(joints):
    n = sum(len(j.channels) for j in joints)
    return parse_bvh(format_bvh(joints, 1 / 30, np.zeros((2, n))))


CONVENTIONS = {
    "axis": (["Hips", "Spine", "Spine1", "Spine2"],
             {side: [f"{side.capitalize()}{n}" for n in ("Shoulder", "Arm", "ForeArm", "Hand")]
              for side in ("left", "right")}, "Spine2"),
    "mixamo": (["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"],
               {side: [f"mixamorig:{side.capitalize()}{n}" for n in ("Shoulder", "Arm", "ForeArm", "Hand")]
                for side in ("left", "right")}, "mixamorig:Spine2"),
    "mocap_bank": (["Hips", "Chest"],
                   {side: [f"{side.capitalize()}{n}" for n in ("Collar", "Shoulder", "Elbow", "Wrist")]
                    for side in ("left", "right")}, "Chest"),
    "unity": (["Hips", "Spine", "Chest", "UpperChest"],
              {side: [f"{n}_{side[0].upper()}" for n in ("Shoulder", "UpperArm", "LowerArm", "Hand")]
               for side in ("left", "right")}, "UpperChest"),
    "unreal": (["pelvis", "spine_01", "spine_02", "spine_03"],
               {side: [f"{n}_{side[0]}" for n in ("clavicle", "upperarm", "lowerarm", "hand")]
                for side in ("left", "right")}, "spine_03"),
    "source": (["pelvis", "spine", "spine1"],
               {side: [f"{side[0]}_{n}" for n in ("clavicle", "upperarm", "forearm", "hand")]
                for side in ("left", "right")}, "spine1"),
    "blender": (["hips", "spine", "chest"],
                {side: [f"{n}.{side[0].upper()}" for n in ("shoulder", "upper_arm", "forearm", "hand")]
                 for side in ("left", "right")}, "chest"),
    "daz": (["hip", "abdomen", "chest"],
            {side: [f"{side[0]}{n}" for n in ("Collar", "Shldr", "ForeArm", "Hand")]
             for side in ("left", "right")}, "chest"),
}
PROFILE_OF = {"axis": "axis", "mixamo": "axis", "mocap_bank": "mocap_bank", "unity": "unity", "unreal": "unity",
              "source": "unity", "blender": "unity", "daz": "daz"}


@pytest.mark.parametrize("channels", [ZXY, SIX], ids=["3 channels", "6 channels"])
@pytest.mark.parametrize("fingers", [(), ("{side}HandIndex1", "{side}HandThumb1")], ids=["", "with fingers"])
@pytest.mark.parametrize("convention", list(CONVENTIONS))
def test_each_convention_is_detected_from_its_hierarchy(convention, channels, fingers):
    spine, arm, torso = CONVENTIONS[convention]
    parsed = motion(skeleton(spine, arm, channels, fingers))
    mapping = parsed.mapping()
    assert mapping.profile == PROFILE_OF[convention]
    # the collarbone (first of each chain) is never the upper arm: the upper arm has the forearm below it
    assert dict(mapping.joints) == {
        "LeftArm": arm["left"][1], "LeftForeArm": arm["left"][2], "LeftHand": arm["left"][3],
        "RightArm": arm["right"][1], "RightForeArm": arm["right"][2], "RightHand": arm["right"][3],
        "Spine": torso}
    frame = next(parsed.pose_frames(mapping=mapping))
    assert set(frame.segments) == {"LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
                                   "Spine"}


def test_left_shoulder_is_the_upper_arm_only_where_the_elbow_hangs_below_it():
    axis = motion(skeleton(*CONVENTIONS["axis"][:2])).mapping()
    cmu = motion(skeleton(*CONVENTIONS["mocap_bank"][:2])).mapping()
    assert axis.joints["LeftArm"] == "LeftArm" and cmu.joints["LeftArm"] == "LeftShoulder"


def test_name_words_and_sides():
    assert name_words("mixamorig:LeftForeArm") == ["left", "fore", "arm"]
    assert side_and_base("UpperArm_L") == ("left", "upperarm")
    assert side_and_base("upperarm_l") == ("left", "upperarm")
    assert side_and_base("l_upperarm") == ("left", "upperarm")
    assert side_and_base("Bip01 R UpperArm") == ("right", "upperarm")
    assert side_and_base("RIGHT_HAND") == ("right", "hand")
    assert side_and_base("Hips") == (None, "hips")


def test_an_explicit_map_overrides_and_fills_in():
    spine, arm, _ = CONVENTIONS["axis"]
    arm = {**arm, "left": ["LeftShoulder", "Oberarm", "Unterarm", "Hand_links"]}
    parsed = motion(skeleton(spine, arm))
    assert "LeftArm" not in parsed.mapping().joints
    mapping = parsed.mapping(parse_map_option(["Oberarm=LeftArm", "Unterarm=LeftForeArm", "Hand_links=LeftHand",
                                               "Spine1=Spine"]))
    assert mapping.joints["LeftArm"] == "Oberarm" and mapping.joints["LeftHand"] == "Hand_links"
    assert mapping.joints["Spine"] == "Spine1" and mapping.joints["RightArm"] == "RightArm"


@pytest.mark.parametrize("items, expected", [
    (["Oberarm"], "JOINT=SEGMENT"),
    (["Oberarm=Head"], "expected one of LeftArm"),
    (["A=LeftArm", "B=LeftArm"], "both 'A' and 'B'"),
])
def test_bad_map_options_are_refused(items, expected):
    with pytest.raises(SkeletonError, match=expected):
        parse_map_option(items)


def test_a_map_naming_a_missing_joint_lists_the_files_joints():
    parsed = motion(skeleton(*CONVENTIONS["axis"][:2]))
    with pytest.raises(BvhError, match="'Oberarm', which the file does not have; its joints: Hips, Spine"):
        parsed.mapping({"Oberarm": "LeftArm"})


def test_an_unmappable_file_is_refused_listing_its_joints(tmp_path, capsys):
    joints = skeleton(["Root", "Torso"], {"left": ["Clav_A", "Bone_A1", "Bone_A2", "Bone_A3"],
                                         "right": ["Clav_B", "Bone_B1", "Bone_B2", "Bone_B3"]})
    path = tmp_path / "odd.bvh"
    path.write_text(format_bvh(joints, 1 / 30, np.zeros((2, sum(len(j.channels) for j in joints)))))
    assert studio_main(["stream-bvh", str(path), "--url", "ws://127.0.0.1:9/ws/pose"]) == 2
    err = capsys.readouterr().err
    assert "none of the joints maps to a pose-stream segment" in err
    assert "Root, Torso, Neck, Clav_A, Bone_A1, Bone_A2, Bone_A3, Clav_B, Bone_B1, Bone_B2, Bone_B3" in err
    assert "--map JOINT=SEGMENT" in err


def test_live_stream_names_map_without_a_hierarchy():
    assert map_stream_names(["UpperArm_L", "LowerArm_L", "Hand_L", "Chest"]) == {
        "UpperArm_L": "LeftArm", "LowerArm_L": "LeftForeArm", "Hand_L": "LeftHand", "Chest": "Spine"}
    # Axis' LeftShoulder is the collarbone: with LeftArm present it maps to nothing
    assert map_stream_names(["LeftShoulder", "LeftArm", "LeftForeArm", "Hips", "Spine3"]) == {
        "LeftArm": "LeftArm", "LeftForeArm": "LeftForeArm", "Spine3": "Spine"}
    assert map_stream_names(["LeftShoulder", "LeftElbow", "LeftWrist"])["LeftShoulder"] == "LeftArm"
    assert map_stream_names(["Sensor7"], {"Sensor7": "RightHand"}) == {"Sensor7": "RightHand"}


def test_twist_bones_between_the_arm_joints_do_not_confuse_the_chain():
    arm = {side: [f"{side.capitalize()}{n}" for n in ("Shoulder", "Arm", "ArmRoll", "ForeArm", "ForeArmRoll",
                                                       "Hand")] for side in ("left", "right")}
    mapping = motion(skeleton(["Hips", "Spine", "Spine1"], arm)).mapping()
    assert mapping.profile == "axis"
    assert [mapping.joints[s] for s in ("LeftArm", "LeftForeArm", "LeftHand", "Spine")] == [
        "LeftArm", "LeftForeArm", "LeftHand", "Spine1"]
