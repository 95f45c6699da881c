"""The episode library and `studio demo` / `studio episodes`: the index, labels that survive
a reindex, soft delete, export, and bad input (unknown ids, traversal, junk files)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from studio.commands.main import main
from studio.episodes import EpisodeLibrary, EpisodeNotFound, InvalidEpisodeRef
from studio.recording import read_episode

STEPS = 12  # conftest.py DEMO_STEPS: the demo episodes' length


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _list_json(capsys, folder: Path, *extra: str) -> list[dict]:
    code, out, _ = _run(capsys, "episodes", "list", "--json", "--data", str(folder), *extra)
    assert code == 0
    return json.loads(out)["episodes"]


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and "episodes.sqlite" not in p.name}


def test_demo_cycles_bed_heights_and_seeds_through_the_scripted_source(demo_folder, capsys):
    episodes = _list_json(capsys, demo_folder)
    assert [e["bed_height_cm"] for e in episodes] == [59.0, 65.0, 71.0, 59.0]
    assert {e["source"] for e in episodes} == {"scripted"}
    assert all(e["steps"] == STEPS and e["status"] == "complete" for e in episodes)
    seeds = [read_episode(e["file"]).metadata.seed for e in episodes]
    assert seeds == [10, 11, 12, 13]


def test_list_json_has_exactly_the_documented_shape(demo_folder, capsys):
    code, out, _ = _run(capsys, "episodes", "list", "--json", "--data", str(demo_folder))
    document = json.loads(out)
    assert code == 0 and list(document) == ["episodes", "total"] and document["total"] == 4
    for entry in document["episodes"]:
        assert set(entry) == {"id", "file", "steps", "bed_height_cm", "source", "status", "labels", "labels_revision"}
        assert set(entry["labels"]) == {"success", "phase_boundary_step", "notes", "split", "tags"}
        assert Path(entry["file"]).is_file() and Path(entry["file"]).stem == entry["id"]


def test_labels_survive_a_reindex_and_a_lost_index(data, capsys):
    first = _list_json(capsys, data)[0]["id"]
    code, _, err = _run(capsys, "episodes", "label", first, "--data", str(data), "--success", "yes",
                        "--phase-boundary", "5", "--notes", "hand slipped once", "--split", "validation",
                        "--tag", "night", "--tag", "clean")
    assert code == 0, err
    expected = {"success": True, "phase_boundary_step": 5, "notes": "hand slipped once", "split": "validation",
                "tags": ["night", "clean"]}
    assert _list_json(capsys, data)[0]["labels"] == expected

    assert _run(capsys, "episodes", "reindex", "--data", str(data))[0] == 0
    assert _list_json(capsys, data)[0]["labels"] == expected
    junk = data / "not-an-id!.mcap"  # a warning is printed once, not once per pass over the folder
    junk.write_bytes(b"junk")
    code, _, err = _run(capsys, "episodes", "reindex", "--data", str(data))
    junk.unlink()
    assert code == 0 and err.count("skipping not-an-id!.mcap") == 1, err

    (data / "episodes.sqlite").unlink()  # the index is only a cache
    assert _list_json(capsys, data)[0]["labels"] == expected

    assert _run(capsys, "episodes", "label", first, "--data", str(data), "--untag", "night", "--split", "unset",
                "--success", "unset")[0] == 0
    labels = _list_json(capsys, data)[0]["labels"]
    assert (labels["tags"], labels["split"], labels["success"]) == (["clean"], None, None)


def test_bad_labels_are_refused_in_one_line_and_change_nothing(data, capsys):
    first = _list_json(capsys, data)[0]["id"]
    before = _digests(data)
    for args in (["--phase-boundary", str(STEPS)], ["--phase-boundary", "-1"], ["--phase-boundary", "soon"],
                 ["--tag", "has space"]):
        code, _, err = _run(capsys, "episodes", "label", first, "--data", str(data), *args)
        assert code == 2 and len(err.strip().splitlines()) == 1, (args, err)
    assert _digests(data) == before


def test_a_tag_both_added_and_removed_or_an_id_exported_twice_is_refused(data, capsys, tmp_path):
    first = _list_json(capsys, data)[0]["id"]
    code, _, err = _run(capsys, "episodes", "label", first, "--tag", "x", "--untag", "x", "--data", str(data))
    assert code == 2 and "--tag and --untag both name x" in err
    assert "x" not in _list_json(capsys, data)[0]["labels"]["tags"]
    code, _, err = _run(capsys, "episodes", "export", "--ids", f"{first},{first}", "--out", str(tmp_path / "e.npz"),
                        "--data", str(data))
    assert code == 2 and "twice" in err and not (tmp_path / "e.npz").exists()


def test_delete_moves_to_trash_and_restore_brings_it_back_unchanged(data, capsys):
    episodes = _list_json(capsys, data)
    victim = episodes[1]["id"]
    digest = hashlib.sha256((data / f"{victim}.mcap").read_bytes()).hexdigest()
    assert _run(capsys, "episodes", "label", victim, "--data", str(data), "--notes", "keep me")[0] == 0

    assert _run(capsys, "episodes", "restore", victim, "--data", str(data))[1] == f"{victim} is not in the trash: nothing to restore\n"
    assert _run(capsys, "episodes", "delete", victim, "--data", str(data))[0] == 0
    assert victim not in [e["id"] for e in _list_json(capsys, data)]
    assert [e["id"] for e in _list_json(capsys, data, "--deleted")] == [victim]
    assert (data / "trash" / f"{victim}.mcap").is_file()
    code, out, _ = _run(capsys, "episodes", "delete", victim, "--data", str(data))  # again: says so, not "deleted"
    assert code == 0 and out.startswith(f"{victim} is in the trash already")

    (data / "episodes.sqlite").unlink()  # still deleted after a rebuild: the trash folder says so
    assert victim not in [e["id"] for e in _list_json(capsys, data)]

    assert _run(capsys, "episodes", "restore", victim, "--data", str(data))[0] == 0
    restored = {e["id"]: e for e in _list_json(capsys, data)}[victim]
    assert restored["labels"]["notes"] == "keep me"
    assert hashlib.sha256((data / f"{victim}.mcap").read_bytes()).hexdigest() == digest


@pytest.mark.parametrize("ref", ["no-such-episode", "../secret", "..", "a/b", "/etc/passwd", "../x.mcap",
                                 "ep id with spaces", "x" * 65, "%2e%2e"])
@pytest.mark.parametrize("action", ["show", "label", "delete", "restore"])
def test_unknown_or_escaping_ids_fail_in_one_line_and_touch_nothing(data, capsys, ref, action):
    outside = data.parent / "x.mcap"
    outside.write_bytes(b"outside the data folder")
    before = _digests(data.parent)
    extra = ["--notes", "hi"] if action == "label" else []
    code, out, err = _run(capsys, "episodes", action, ref, "--data", str(data), *extra)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("studio episodes: error:")
    assert _digests(data.parent) == before


def test_library_rejects_traversal_and_names_the_data_folder(data):
    with EpisodeLibrary(data) as library:
        with pytest.raises(InvalidEpisodeRef, match="escapes the data folder"):
            library.get("../../etc/passwd")
        with pytest.raises(InvalidEpisodeRef, match="inside the data folder"):
            library.get(str(data.parent / "elsewhere.mcap"))
        with pytest.raises(EpisodeNotFound, match="no episode 'nope'"):
            library.get("nope")
        real = library.list()[0]
        assert library.get(str(data / real.file)).id == real.id  # a path inside the folder is fine


def test_junk_files_are_skipped_with_a_warning_and_never_deleted(data, capsys):
    (data / "junk.mcap").write_bytes(np.random.default_rng(0).bytes(5000))
    (data / "notes.mcap").write_text("these are my notes, not an episode\n")
    (data / "empty.mcap").write_bytes(b"")
    (data / "bad name!.mcap").write_bytes((data / next(data.glob("*.mcap")).name).read_bytes())
    (data / next(data.glob("*.mcap")).with_suffix(".labels.json").name).write_text("{not json")
    before = _digests(data)

    code, out, err = _run(capsys, "episodes", "list", "--json", "--data", str(data))
    assert code == 0
    assert len(json.loads(out)["episodes"]) == 4
    for name in ("junk.mcap", "notes.mcap", "empty.mcap", "bad name!.mcap", ".labels.json"):
        assert name in err
    assert all(line.startswith("studio episodes: warning: ") for line in err.strip().splitlines())
    assert _digests(data) == before
    assert not (data / "recovered").exists()


def test_export_npz_writes_eipl_arrays(demo_folder, tmp_path, capsys):
    out = tmp_path / "train.npz"
    code, _, err = _run(capsys, "episodes", "export", "--format", "npz", "--out", str(out), "--data", str(demo_folder))
    assert code == 0, err
    arrays = np.load(out)
    n = 4
    assert arrays["images_left"].shape == (n, STEPS, 64, 64, 3) and arrays["images_left"].dtype == np.uint8
    assert arrays["image_right0"].shape == (n, 64, 64, 3) and arrays["image_right0"].dtype == np.uint8
    assert arrays["joints"].shape == (n, STEPS, 28)
    ids = [e["id"] for e in _list_json(capsys, demo_folder)]
    assert list(arrays["ids"]) == ids
    episode = read_episode(demo_folder / f"{ids[2]}.mcap")
    assert np.array_equal(arrays["images_left"][2], episode.images_left)
    assert np.array_equal(arrays["image_right0"][2], episode.images_right[0])
    assert np.array_equal(arrays["joints"][2, :, :14], episode.joint_angles_rad.astype(np.float32))
    assert np.array_equal(arrays["joints"][2, :, 14:], episode.joint_torques_nm.astype(np.float32))


def test_an_export_of_unequal_episodes_cuts_them_to_the_shortest_and_says_how_long_the_longest_was(tmp_path):
    from types import SimpleNamespace

    from studio.episodes.export import export_npz

    def episode(steps):
        return SimpleNamespace(steps=steps, images_left=np.zeros((steps, 8, 8, 3), np.uint8),
                               images_right=np.zeros((steps, 8, 8, 3), np.uint8),
                               joint_angles_rad=np.zeros((steps, 14)), joint_torques_nm=np.zeros((steps, 14)),
                               metadata=SimpleNamespace(bed_height_cm=65.0, joint_names=[f"j{i}" for i in range(14)]))

    (tmp_path / "taken.npz").mkdir()
    with pytest.raises(ValueError, match="is a folder"):
        export_npz([("long", episode(12))], tmp_path / "taken.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken.npz"]  # nothing left half-written
    result = export_npz([("long", episode(12)), ("short", episode(5))], tmp_path / "cut.npz")
    assert (result.steps, result.longest_steps) == (5, 12)  # the page warns of the cut from these
    assert np.load(result.path)["joints"].shape == (2, 5, 28)


def test_export_of_a_split_with_no_episodes_is_a_clear_error(demo_folder, tmp_path, capsys):
    code, _, err = _run(capsys, "episodes", "export", "--out", str(tmp_path / "x.npz"), "--split", "train",
                        "--data", str(demo_folder))
    assert code == 2 and "no episodes match" in err
    assert not (tmp_path / "x.npz").exists()


def test_show_reports_metadata_and_labels(demo_folder, capsys):
    first = _list_json(capsys, demo_folder)[0]["id"]
    code, out, _ = _run(capsys, "episodes", "show", first, "--json", "--data", str(demo_folder))
    shown = json.loads(out)
    assert code == 0
    assert (shown["id"], shown["steps"], shown["bed_height_cm"], shown["seed"]) == (first, STEPS, 59.0, 10)
    assert shown["phase_changes"] == [{"step": 1, "phase": "reach"}]


@pytest.mark.parametrize("seed", ["99999999999999999999", "-1", "1e20"])
def test_demo_refuses_a_seed_out_of_range_and_writes_nothing(tmp_path, capsys, seed):
    # such a seed was written into the episode, then failed every read of the folder's index
    with pytest.raises(SystemExit) as exit_:
        _run(capsys, "demo", "--episodes", "1", "--seed", seed, "--data", str(tmp_path))
    assert exit_.value.code == 2 and "a seed is a whole number from 0 to 4294967295" in capsys.readouterr().err
    assert list(tmp_path.glob("*.mcap")) == []


def test_demo_refuses_bed_heights_out_of_range(tmp_path, capsys):
    code, _, err = _run(capsys, "demo", "--episodes", "1", "--bed-heights", "59,90", "--data", str(tmp_path))
    assert code == 2 and "90" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.glob("*.mcap")) == []


def test_an_unreadable_index_is_set_aside_and_rebuilt_from_the_files(data, capsys):
    labelled = _list_json(capsys, data)[0]["id"]
    assert _run(capsys, "episodes", "label", labelled, "--data", str(data), "--success", "no")[0] == 0
    (data / "episodes.sqlite").write_bytes(b"this is not a database" * 100)
    episodes = _list_json(capsys, data)
    assert len(episodes) == 4 and episodes[0]["labels"]["success"] is False
    assert (data / "episodes.sqlite.unreadable").read_bytes() == b"this is not a database" * 100


def test_listing_a_missing_data_folder_says_so_and_creates_nothing(tmp_path, capsys):
    code, _, err = _run(capsys, "episodes", "list", "--data", str(tmp_path / "typo"))
    assert code == 2 and "does not exist" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "typo").exists()
