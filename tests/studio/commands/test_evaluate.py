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


def test_eval_progress_jsonl_prints_a_line_per_trial_and_the_json_result_last():
    """`--progress-jsonl` (for the job runner): a trial line and a progress line as each trial ends,
    then the same document `--json` prints, as a result line; with --json too it is refused."""
    common = ["eval", "--policy", "scripted", "--trials", "1", "--bed-heights", "56,59", "--steps", "5",
              "--workers", "1"]
    proc = _studio(*common, "--progress-jsonl")
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [line["type"] for line in lines] == ["trial", "progress", "trial", "progress", "result"]
    assert [line["bed_height_cm"] for line in lines if line["type"] == "trial"] == [56, 59]
    assert {"reaching_success", "lifting_success", "reasons", "trial"} <= set(lines[0])
    assert [(line["step"], line["steps"]) for line in lines if line["type"] == "progress"] == [(1, 2), (2, 2)]
    assert lines[3]["eta_s"] == 0 and lines[3]["elapsed_s"] > 0
    summary = json.loads(_studio(*common, "--json").stdout)
    assert {k: v for k, v in lines[-1].items() if k != "type"} == summary
    refused = _studio(*common, "--json", "--progress-jsonl")
    assert refused.returncode == 2 and "give one of --json" in refused.stderr and refused.stdout == ""


PNG_SIZE_PX = (800, 400)


def _check_pngs(folder, names):
    from PIL import Image

    assert sorted(p.name for p in folder.iterdir()) == sorted(names)
    for name in names:
        path = folder / name
        assert path.stat().st_size <= 200_000, name
        with Image.open(path) as image:
            assert image.format == "PNG" and image.size == PNG_SIZE_PX, name


def test_eval_plots_writes_the_torque_and_height_pngs_and_skips_a_b_for_the_scripted_policy(tmp_path):
    """--plots DIR on a real scripted eval (1 trial at each of two heights, in two worker processes):
    DIR is made, the JSON lists the two PNGs and says why sknet_ab.png is not there."""
    folder = tmp_path / "new" / "plots"
    proc = _studio("eval", "--policy", "scripted", "--trials", "1", "--bed-heights", "56,59", "--workers", "2",
                   "--json", "--plots", str(folder))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["plots"] == [str(folder / "wrist_torque.png"), str(folder / "hand_height.png")]
    assert "no trial recorded SKNet a / b" in out["plots_skipped"]["sknet_ab.png"]
    assert [r["reaching_success"] for r in out["results"]] == [1, 1]
    _check_pngs(folder, ["wrist_torque.png", "hand_height.png"])


def test_eval_plots_are_listed_in_the_text_output_and_the_progress_result_line(tmp_path):
    common = ["eval", "--policy", "scripted", "--trials", "1", "--bed-heights", "59", "--steps", "5",
              "--workers", "1"]
    text = _studio(*common, "--plots", str(tmp_path / "text"))
    assert text.returncode == 0, text.stderr
    assert f"plot: {tmp_path / 'text' / 'wrist_torque.png'}" in text.stdout
    assert "plot: sknet_ab.png skipped: no trial recorded SKNet a / b" in text.stdout
    jsonl = _studio(*common, "--progress-jsonl", "--plots", str(tmp_path / "jsonl"))
    assert jsonl.returncode == 0, jsonl.stderr
    result = json.loads(jsonl.stdout.splitlines()[-1])
    assert result["type"] == "result"
    assert result["plots"] == [str(tmp_path / "jsonl" / n) for n in ("wrist_torque.png", "hand_height.png")]
    assert "sknet_ab.png" in result["plots_skipped"]


def test_eval_plots_into_a_file_is_refused_before_any_trial(tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("mine")
    proc = _studio("eval", "--policy", "scripted", "--trials", "1", "--bed-heights", "59", "--json",
                   "--plots", str(taken), "--trials-out", str(tmp_path / "trials.jsonl"))
    assert proc.returncode == 2
    assert "--plots" in proc.stderr and "not a folder" in proc.stderr and proc.stdout == ""
    assert taken.read_text() == "mine" and not (tmp_path / "trials.jsonl").exists()


@pytest.mark.parametrize("args, message", [
    (("--trials-out", "{tmp}"), "--trials-out: {tmp} is a folder"),  # was a traceback after every trial
    (("--trials-out", "{tmp}/no/such/trials.jsonl"), "--trials-out: cannot write into"),
    (("--bed-heights", "59,59"), "each bed height once"),  # was counted twice
    (("--bed-heights", "10"), "bed height must be within 54-73 cm"),
    (("--steps", "0"), "--steps must be 1-1200"),
    (("--workers", "0"), "--workers must be at least 1"),
])
def test_bad_eval_options_are_refused_in_one_line_before_any_trial(tmp_path, args, message):
    args = tuple(a.format(tmp=tmp_path) for a in args)
    proc = _studio("eval", "--policy", "scripted", "--trials", "1", "--bed-heights", "59", "--json", *args)
    assert proc.returncode == 2 and proc.stdout == ""
    # one line of error (argparse's own refusals print the usage above it)
    assert message.format(tmp=tmp_path) in proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr


def test_eval_of_the_shipped_policy_plots_its_a_b_per_modality_too(tmp_path):
    """The shipped SKNet policy, one trial at 65 cm: all three PNGs, and the trial's record holds a
    and b = 1 - a per step for the angle and torque modalities."""
    from policy.pretrained import PRETRAINED_SKNET

    folder, trials = tmp_path / "plots", tmp_path / "trials.jsonl"
    proc = _studio("eval", "--checkpoint", str(PRETRAINED_SKNET), "--trials", "1", "--bed-heights", "65",
                   "--workers", "1", "--json", "--plots", str(folder), "--trials-out", str(trials))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert [p.rsplit("/", 1)[-1] for p in out["plots"]] == ["wrist_torque.png", "hand_height.png", "sknet_ab.png"]
    assert "plots_skipped" not in out
    _check_pngs(folder, ["wrist_torque.png", "hand_height.png", "sknet_ab.png"])
    record = json.loads(trials.read_text())
    steps = len(record["wrist_torque_nm"])
    assert steps == 260
    for modality in ("angle", "torque"):
        a, b = record["sk_a"][modality], record["sk_b"][modality]
        assert len(a) == len(b) == steps
        assert all(0.0 <= v <= 1.0 and abs(v + w - 1.0) <= 2e-4 for v, w in zip(a, b))
