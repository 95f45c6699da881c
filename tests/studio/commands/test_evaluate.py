"""`studio eval --json` and `studio bench sim --json` print one JSON object of the documented shape."""

import json
import subprocess
import sys

import pytest


def _studio(*args, timeout=300):
    proc = subprocess.run([sys.executable, "-m", "studio", *args], capture_output=True, text=True, timeout=timeout)
    return proc


def test_eval_scripted_json_shape_and_known_flags():
    proc = _studio("eval", "--policy", "scripted", "--trials", "1", "--bed-heights", "56,59", "--json",
                   "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {"policy", "results"}  # no command_noise key unless --noise-rad pushed the trials
    assert out["policy"] == "scripted"
    assert [r["bed_height_cm"] for r in out["results"]] == [56, 59]
    assert [r["known"] for r in out["results"]] == [False, True]
    for row in out["results"]:
        assert set(row) == {"bed_height_cm", "known", "trials", "reaching_success", "lifting_success"}
        assert row["trials"] == 1
        assert row["reaching_success"] == 1 and row["lifting_success"] == 1
    assert proc.stderr.strip() == ""  # no progress bar when --json goes to a pipe


@pytest.mark.parametrize("args,message", [
    (["--bed-heights", "90"], "54-73"),
    (["--bed-heights", "abc"], "numbers"),
    (["--trials", "0"], "at least 1"),
])
def test_eval_bad_arguments_fail_in_one_line(args, message):
    proc = _studio("eval", "--policy", "scripted", *args, "--json")
    assert proc.returncode != 0
    assert message in proc.stderr
    assert proc.stdout == ""


def test_eval_draws_only_the_scenes_asked_for_and_every_draw_by_default(tmp_path):
    """--min-along-cm 2 --along-side head: each trial is the next draw with the mannequin ≥ 2 cm
    toward the bed's head end (the JSON says so); without them the trials are draws 0, 1, .. as
    before; a request no draw can meet is refused."""
    from studio.evaluation.scenes import SceneDraw, trial_seed
    from studio.sim.world import MannequinPlacement

    seeds = {}
    for name, extra in (("every", []), ("head", ["--min-along-cm", "2", "--along-side", "head"])):
        out = tmp_path / f"{name}.jsonl"
        proc = _studio("eval", "--policy", "scripted", "--trials", "3", "--bed-heights", "59", "--steps", "5",
                       "--workers", "1", "--json", "--trials-out", str(out), *extra)
        assert proc.returncode == 0, proc.stderr
        report = json.loads(proc.stdout)
        seeds[name] = [json.loads(line)["seed"] for line in out.read_text().splitlines()]
        if name == "every":
            assert "scenes" not in report
        else:
            assert report["scenes"] == {"seed": 0, "placement_xy_m": 0.03, "min_along_body_m": 0.02, "along_side": "head"}
    assert seeds["every"] == [trial_seed(0, 59.0, k) for k in range(3)]
    assert seeds["head"] == SceneDraw(min_along_body_m=0.02, along_side="head").draw_seeds(59.0, 3)
    assert all(MannequinPlacement.sample(s).dx_m <= -0.02 for s in seeds["head"])
    for args, message in ((["--min-along-cm", "2.5"], "at most 0.8"), (["--placement-cm", "6"], "--placement-cm"),
                          (["--min-along-cm", "-1"], "--min-along-cm")):
        refused = _studio("eval", "--policy", "scripted", "--trials", "1", *args, "--json")
        assert refused.returncode == 2 and message in refused.stderr and refused.stdout == "", args


def test_the_placement_range_reaches_the_trials_world_and_their_record():
    """--placement-cm scales the mannequin's offset (the same draw: dx, dy ∝ the range, yaw alike),
    and each trial records the range it was drawn in (research.shared_failures reads it)."""
    import numpy as np

    from studio.evaluation.runner import PolicySpec, run_trial
    from studio.evaluation.scenes import SceneDraw
    from studio.sim.world import World, WorldConfig

    world = World(WorldConfig(render=False))
    necks, records = {}, {}
    for xy_m in (0.0, 0.03, 0.05):
        records[xy_m] = run_trial(PolicySpec(kind="scripted"), 59.0, 1, 4, steps=1, world=world,
                                  scenes=SceneDraw(placement_xy_m=xy_m))
        necks[xy_m] = world.truth().neck_pos_m[:2].copy()
    world.close()
    offset_3, offset_5 = necks[0.03] - necks[0.0], necks[0.05] - necks[0.0]
    assert np.linalg.norm(offset_3) > 0.005
    np.testing.assert_allclose(offset_5, offset_3 * 5 / 3, atol=0.002)
    assert [records[x].placement_xy_m for x in (0.0, 0.03, 0.05)] == [0.0, 0.03, 0.05]
    assert len({records[x].seed for x in records}) == 1  # the same draw, scaled


def test_eval_missing_checkpoint_is_a_clear_error(tmp_path):
    proc = _studio("eval", "--checkpoint", str(tmp_path / "nope.pt"), "--json")
    assert proc.returncode == 2
    assert "checkpoint not found" in proc.stderr


def test_bench_sim_json_shape():
    proc = _studio("bench", "sim", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ("steps", "wall_s", "realtime_factor", "floor_s", "overhead_ratio", "render_ms_per_image",
                "compliance", "record_overhead_ratio", "episode_bytes"):
        assert key in out, key
    assert out["steps"] == 260
    assert set(out["compliance"]) == {"soft_cm_at_3n", "hard_cm_at_8n"}
    assert out["overhead_ratio"] == pytest.approx(out["wall_s"] / out["floor_s"], rel=0.01)
    assert out["episode_bytes"] > 0
