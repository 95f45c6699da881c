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
