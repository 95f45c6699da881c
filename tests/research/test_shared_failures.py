"""research.shared_failures: scenes several policies fail, counted over `studio eval --trials-out` files."""

import json
from pathlib import Path

import pytest

from research import shared_failures
from studio.evaluation.runner import TrialResult
from studio.evaluation.scenes import trial_seed
from studio.evaluation.success import TrialVerdict
from studio.sim.world import MannequinPlacement


def _trial(height_cm: float, trial: int, ok: bool, reason: str = "left wrist torque", reached: bool | None = None
           ) -> TrialResult:
    reached = ok if reached is None else reached
    verdict = TrialVerdict(reaching_success=reached, lifting_success=ok, insertion_step=None, lift_onset_step=None,
                           max_reach_wrist_torque_nm=0.5, max_torso_pitch_deg=0.0, reasons=[] if ok else [reason])
    return TrialResult(policy="sknet", bed_height_cm=height_cm, trial=trial, seed=trial_seed(0, height_cm, trial),
                       verdict=verdict, left_hand_height_m=[], wrist_torque_nm=[])


def _write(path: Path, failing: set[int], trials: int = 20, height_cm: float = 65.0) -> str:
    path.write_text("".join(_trial(height_cm, k, k not in failing).model_dump_json() + "\n" for k in range(trials)))
    return str(path)


def test_scenes_failed_by_several_policies_are_listed_with_where_the_mannequin_lay(tmp_path, capsys):
    a = _write(tmp_path / "a.jsonl", {1, 2, 3})
    b = _write(tmp_path / "b.jsonl", {2, 3, 7})
    c = _write(tmp_path / "c.jsonl", {3, 9})
    assert shared_failures.main([f"a={a}", f"b={b}", f"c={c}", "--min-policies", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scenes"] == 20
    assert report["failed_by_n_policies"] == {"1": 3, "2": 1, "3": 1}  # 1, 7, 9 once; 2 twice; 3 thrice
    listed = {s["trial"]: s["policies_failed"] for s in report["shared"]}
    assert listed == {2: 2, 3: 3}
    dx_cm = 100 * MannequinPlacement.sample(trial_seed(0, 65.0, 3)).dx_m
    assert next(s["dx_cm"] for s in report["shared"] if s["trial"] == 3) == pytest.approx(dx_cm, abs=0.01)
    assert (report["policies"]["a"]["failures"], report["policies"]["a"]["on_shared_scenes"]) == (3, 2)
    # the side is the mannequin's: at least 2 cm toward the head end is dx <= -2 cm (the head lies at -x)
    dx_m = [MannequinPlacement.sample(trial_seed(0, 65.0, k)).dx_m for k in range(20)]
    side = ["head" if dx <= -0.02 else "feet" if dx >= 0.02 else "between" for dx in dx_m]
    assert report["scenes_by_side"] == {k: side.count(k) for k in set(side)}
    assert len(set(side)) == 3  # all three sides are among these scenes, so a swapped sign would show
    a_failed_by_side = {k: sum(side[t] == k for t in (1, 2, 3)) / side.count(k) for k in set(side)}
    assert report["policies"]["a"]["failure_rate_by_side"] == pytest.approx(a_failed_by_side, abs=1e-4)


def test_a_reach_that_does_not_lift_is_a_failure(tmp_path, capsys):
    a = tmp_path / "a.jsonl"
    a.write_text(_trial(65.0, 0, ok=False, reason="torso pitch 12 deg", reached=True).model_dump_json() + "\n"
                 + _trial(65.0, 1, ok=True).model_dump_json() + "\n")
    b = _write(tmp_path / "b.jsonl", {0}, trials=2)
    assert shared_failures.main([f"a={a}", f"b={b}", "--min-policies", "2"]) == 0
    text = capsys.readouterr().out
    assert "failed by n policies: {'2': 1}" in text
    assert "a: torso pitch 12 deg" in text and "b: left wrist torque" in text  # each policy's own reason


def test_only_the_scenes_every_policy_ran_are_compared(tmp_path, capsys):
    a = _write(tmp_path / "a.jsonl", {1}, trials=10)
    b = _write(tmp_path / "b.jsonl", {1, 15}, trials=20)  # trial 15 only b ran: not compared
    assert shared_failures.main([f"a={a}", f"b={b}", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scenes"] == 10 and report["policies"]["b"]["failures"] == 1


def test_bad_input_is_refused_with_the_file_and_line(tmp_path, capsys):
    good = _write(tmp_path / "good.jsonl", set())
    bad = tmp_path / "bad.jsonl"
    bad.write_text(_trial(65.0, 0, True).model_dump_json() + "\n{\"policy\": \"sknet\"}\n")
    with pytest.raises(SystemExit, match=r"bad.jsonl:2: not a studio eval --trials-out line"):
        shared_failures.main([f"a={good}", f"b={bad}"])
    with pytest.raises(SystemExit, match="missing.jsonl"):
        shared_failures.main([f"a={good}", f"b={tmp_path / 'missing.jsonl'}"])
    other = _write(tmp_path / "other.jsonl", set(), height_cm=59.0)
    with pytest.raises(SystemExit, match="share no scene"):
        shared_failures.main([f"a={good}", f"b={other}"])
    with pytest.raises(SystemExit):  # argparse: a NAME without files, twice the same NAME
        shared_failures.main(["a"])
    with pytest.raises(SystemExit):
        shared_failures.main([f"a={good}", f"a={good}"])
    assert "each NAME once" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="read twice"):
        shared_failures.main([f"a={good},{good}", f"b={good}"])
    for option, message in ((["--min-policies", "0"], "--min-policies must be 1..2"),
                            (["--far-cm", "-1"], "--far-cm"), (["--far-cm", "nan"], "--far-cm")):
        with pytest.raises(SystemExit):
            shared_failures.main([f"a={good}", f"b={good}", *option])
        assert message in capsys.readouterr().err


def _pressing_trial(trial: int, torque_nm: list[float], palm_over_mattress_cm: list[float], lift_onset_step: int | None,
                    insertion_step: int | None = 2, height_cm: float = 65.0) -> TrialResult:
    verdict = TrialVerdict(reaching_success=False, lifting_success=False, insertion_step=insertion_step,
                           lift_onset_step=lift_onset_step, max_reach_wrist_torque_nm=max(torque_nm),
                           max_torso_pitch_deg=30.0, reasons=["left wrist torque during reaching"])
    return TrialResult(policy="sknet", bed_height_cm=height_cm, trial=trial, seed=trial_seed(0, height_cm, trial),
                       verdict=verdict, left_hand_height_m=[(height_cm + h) / 100 for h in palm_over_mattress_cm],
                       wrist_torque_nm=torque_nm)


def test_a_pressed_reach_says_at_which_step_and_how_high_over_the_mattress_it_first_pressed(tmp_path, capsys):
    palm_cm = [20.0, 15.0, 13.0, 9.0, 4.0, 2.0, 2.0, 2.0]
    trials = [
        _pressing_trial(0, [0.2, 0.4, 1.3, 0.5, 0.3, 0.2, 2.0, 2.5], palm_cm, lift_onset_step=6),  # down, step 2
        _pressing_trial(1, [0.2, 0.4, 0.5, 0.5, 0.3, -1.1, 2.0, 2.5], palm_cm, lift_onset_step=6),  # low, step 5
        # over the limit only from the lift onset on: the reach did not press
        _pressing_trial(2, [0.2, 0.4, 0.5, 0.5, 0.3, 0.2, 2.0, 2.5], palm_cm, lift_onset_step=6),
        # no lift: reaching ends the step after the insertion (step 4), so step 6's 2.0 N·m is not the reach's
        _pressing_trial(3, [0.2, 0.4, 0.5, 0.5, 0.3, 0.2, 2.0, 2.5], palm_cm, lift_onset_step=None, insertion_step=4),
    ]
    path = tmp_path / "a.jsonl"
    path.write_text("".join(t.model_dump_json() + "\n" for t in trials))
    assert shared_failures.main([f"a={path}", "--min-policies", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    pressed = {s["trial"]: s["pressed"].get("a") for s in report["shared"]}
    assert pressed[0] == {"step": 2, "palm_over_mattress_cm": 13.0, "where": "down"}
    assert pressed[1] == {"step": 5, "palm_over_mattress_cm": 2.0, "where": "low"}
    assert pressed[2] is None and pressed[3] is None
    assert report["policies"]["a"]["pressed"] == {"down": 1, "low": 1}

    assert shared_failures.main([f"a={path}", "--min-policies", "1"]) == 0
    text = capsys.readouterr().out
    assert "a first over 1 N·m at step 2, palm 13.0 cm over the mattress (on the way down)" in text
    assert "pressed in the reach 1 on the way down, 1 low" in text
