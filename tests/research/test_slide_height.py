"""research.slide_height: how low a policy's palm comes in the reach against a reference on the same scenes."""

import json
from pathlib import Path

import pytest

from research import slide_height
from studio.evaluation.runner import TrialResult
from studio.evaluation.scenes import trial_seed
from studio.evaluation.success import TrialVerdict


def _trial(height_cm: float, trial: int, palm_over_mattress_cm: list[float], lift_onset_step: int | None = None,
           insertion_step: int | None = None, ok: bool = True) -> TrialResult:
    verdict = TrialVerdict(reaching_success=ok, lifting_success=ok, insertion_step=insertion_step,
                           lift_onset_step=lift_onset_step, max_reach_wrist_torque_nm=0.5, max_torso_pitch_deg=30.0,
                           reasons=[] if ok else ["left hand never touched the neck or back"])
    return TrialResult(policy="sknet", bed_height_cm=height_cm, trial=trial, seed=trial_seed(0, height_cm, trial),
                       verdict=verdict, left_hand_height_m=[(height_cm + z) / 100 for z in palm_over_mattress_cm],
                       wrist_torque_nm=[0.0] * len(palm_over_mattress_cm))


def _write(path: Path, trials: list[TrialResult]) -> str:
    path.write_text("".join(t.model_dump_json() + "\n" for t in trials))
    return str(path)


# a reach that comes down from 30 cm to a slide at `slide` cm, then lifts (at step 6) to 1 cm for a step:
# the lift's readings are not the reach's, so the 1 cm never counts
def _reach(slide: float) -> list[float]:
    return [30.0, 20.0, 10.0, 6.0, slide + 0.3, slide, 1.0, 5.0]


def test_the_lowest_reaching_palm_is_compared_with_the_reference_scene_by_scene(tmp_path, capsys):
    ref = _write(tmp_path / "ref.jsonl", [_trial(h, k, _reach(3.5 + 0.01 * k), lift_onset_step=6)
                                           for h in (62.0, 71.0) for k in range(5)])
    low = _write(tmp_path / "low.jsonl", [_trial(62.0, k, _reach(3.5 + 0.01 * k), lift_onset_step=6) for k in range(5)]
                 + [_trial(71.0, k, _reach(2.4 + 0.01 * k), lift_onset_step=6, ok=k != 3) for k in range(5)])
    assert slide_height.main([f"demo={ref}", f"low={low}", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["reference"]["71"] == {"trials": 5, "median_cm": 3.52, "lowest_cm": 3.5}
    rows = report["policies"]["low"]
    assert rows["62"]["median_vs_reference_cm"] == pytest.approx(0.0)
    assert rows["71"]["median_vs_reference_cm"] == pytest.approx(-1.1)  # lower is negative
    assert rows["71"]["lowest_cm"] == pytest.approx(2.4)
    assert rows["71"]["failed_lows_cm"] == [2.43] and rows["62"]["failed_lows_cm"] == []


def test_the_reach_ends_where_the_checker_ends_it():
    # no lift: the reach ends the step after the insertion (step 4: the slide's 3.8, not its 3.5 after)
    assert slide_height.reach_low_cm(_trial(65.0, 0, _reach(3.5), insertion_step=4)) == pytest.approx(3.8)
    # neither: every step is the reach
    assert slide_height.reach_low_cm(_trial(65.0, 0, _reach(3.5))) == pytest.approx(1.0)
    assert slide_height.reach_low_cm(_trial(65.0, 0, [])) is None


def test_bad_input_is_refused_with_the_file_and_line(tmp_path, capsys):
    good = _write(tmp_path / "good.jsonl", [_trial(65.0, k, _reach(3.5), lift_onset_step=6) for k in range(3)])
    bad = tmp_path / "bad.jsonl"
    bad.write_text("{\"policy\": \"sknet\"}\n")
    with pytest.raises(SystemExit, match=r"bad.jsonl:1: not a studio eval --trials-out line"):
        slide_height.main([f"ref={good}", f"b={bad}"])
    with pytest.raises(SystemExit, match="missing.jsonl"):
        slide_height.main([f"ref={tmp_path / 'missing.jsonl'}", f"b={good}"])
    other = _write(tmp_path / "other.jsonl", [_trial(59.0, 0, _reach(3.5), lift_onset_step=6)])
    with pytest.raises(SystemExit, match="shares no scene with the reference"):
        slide_height.main([f"ref={good}", f"b={other}"])
    with pytest.raises(SystemExit):
        slide_height.main([f"ref={good}", f"ref={good}"])
    assert "each NAME once" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a policy is needed beside the reference
        slide_height.main([f"ref={good}"])
