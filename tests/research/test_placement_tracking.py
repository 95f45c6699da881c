"""research.placement_tracking: how far a policy's left palm follows where the neck lies."""

import json
from pathlib import Path

import numpy as np
import pytest

from research import placement_tracking

ROOT = Path(__file__).resolve().parents[2]

SHIPPED = ROOT / "policy" / "pretrained" / "sknet_dagger.pt"


def test_the_landing_is_the_first_step_after_the_start_with_the_palm_low_enough():
    bed_m = 0.6
    heights = np.full(200, bed_m + 0.3)
    heights[10] = bed_m + 0.05          # low before the palm counts: ignored
    heights[70:] = bed_m + 0.1          # within 12 cm from step 70 on
    palm = [np.array([0.0, 0.0, z]) for z in heights]
    assert placement_tracking.landing_step(palm, bed_m) == 70
    assert placement_tracking.landing_step(palm[:70], bed_m) is None


def test_the_demonstrator_lands_where_the_neck_is():
    # it knows the neck: palm minus neck is the same in every scene, so the slope is ~1 and the
    # offset's spread a few millimetres, along the body and across it; along the body it comes
    # down where its descent is aimed, toward the head from the neck (across it, beside the body,
    # ~28 cm off)
    from studio.teleop.scripted import HOVER_X_OFFSET_M, SLIDE_X_OFFSET_M

    out = placement_tracking.measure("scripted", trials=2, seed=2000)
    assert out["trials"] == 6 and out["missed"] == 0 and "drive" not in out
    for axis in ("along_body_x", "across_y"):
        assert out[axis]["slope"] == pytest.approx(1.0, abs=0.15)
        assert out[axis]["palm_minus_neck_spread_cm"] < 0.5
    aimed_cm = 100 * (SLIDE_X_OFFSET_M + HOVER_X_OFFSET_M)
    assert out["along_body_x"]["palm_minus_neck_mean_cm"] == pytest.approx(aimed_cm, abs=0.6)
    assert out["across_y"]["palm_minus_neck_mean_cm"] < -20.0


def test_a_checkpoint_is_driven_with_the_drive_options_given(monkeypatch, capsys):
    seen = []
    real_make_source = placement_tracking.make_source

    def recording_make_source(policy_spec, world, seed):
        seen.append(policy_spec)
        # the demonstrator stands in for the checkpoint: only the spec handed over is checked
        return real_make_source(placement_tracking.PolicySpec(kind="scripted"), world, seed)

    monkeypatch.setattr(placement_tracking, "make_source", recording_make_source)
    placement_tracking.main([str(SHIPPED), "--trials", "1", "--torque-feedforward", "right"])
    out = json.loads(capsys.readouterr().out)
    assert len(seen) == 3
    assert all(s.kind == "checkpoint" and s.checkpoint == str(SHIPPED) and s.torque_feedforward == "right"
               for s in seen)
    assert out["drive"]["torque_feedforward"] == "right"


def test_drive_options_are_refused_for_the_demonstrator_and_a_bad_decay_or_checkpoint_is_refused(tmp_path):
    with pytest.raises(SystemExit, match="scripted demonstrator has none"):
        placement_tracking.main(["scripted", "--torque-feedforward", "right"])
    with pytest.raises(SystemExit, match="finite"):
        placement_tracking.main([str(SHIPPED), "--temporal-ensemble", "nan"])
    with pytest.raises(SystemExit, match="checkpoint not found"):
        placement_tracking.main([str(tmp_path / "missing.pt")])


def _linear_right_view(rng, n=120, coords=10):
    """Points that move linearly with the placement: mean + Z @ A (dx, dy, yaw, height)."""
    z = np.c_[rng.uniform(-0.03, 0.03, (n, 2)), rng.uniform(-0.05, 0.05, n), rng.choice([0.56, 0.65, 0.71], n)]
    a = rng.normal(0.0, 2.0, (4, coords))
    return z, 0.5 + (z - z.mean(axis=0)) @ a, a


def test_the_calibration_reads_dx_from_the_points_and_the_gain_scales_only_the_along_body_part():
    z, points, a = _linear_right_view(np.random.default_rng(0))
    cal = placement_tracking.RightViewCalibration.fit(points, z)
    assert cal.readout_rms_cm < 1e-6  # exact on noise-free linear points, held out too
    np.testing.assert_allclose(cal.dx_direction, a[0], atol=1e-8)
    read = lambda p: cal.readout[0] + cal.readout[1:] @ p  # noqa: E731
    p = points[7]
    np.testing.assert_allclose(cal.dx_gain(1.0)(p), p)
    for gain in (0.0, 2.0):
        edited = cal.dx_gain(gain)(p)
        # the edited points read `gain` times as far along the body from the mean ...
        assert read(edited) - cal.mean_dx_m == pytest.approx(gain * (z[7, 0] - cal.mean_dx_m), abs=1e-9)
        # ... and moved only along u: dy, yaw and the height read from them as before
        np.testing.assert_allclose(edited - p, (gain - 1.0) * (z[7, 0] - cal.mean_dx_m) * a[0], atol=1e-9)
    np.testing.assert_allclose(cal.frozen()(p), points.mean(axis=0))


def test_too_few_calibration_scenes_or_a_bad_gain_are_refused():
    z, points, _ = _linear_right_view(np.random.default_rng(1), n=12)
    with pytest.raises(ValueError, match="too few"):
        placement_tracking.RightViewCalibration.fit(points, z)
    for argv, message in (([str(SHIPPED), "--right-dx-gain", "-1"], ">= 0"),
                          ([str(SHIPPED), "--right-dx-gain", "nan"], ">= 0"),
                          ([str(SHIPPED), "--freeze-right-points", "--calibration-scenes", "2"], "at least 4"),
                          (["scripted", "--right-dx-gain", "2"], "scripted demonstrator has none")):
        with pytest.raises(SystemExit, match=message):
            placement_tracking.main(argv)
    with pytest.raises(SystemExit):  # one edit at a time
        placement_tracking.main([str(SHIPPED), "--right-dx-gain", "2", "--freeze-right-points"])


def test_frozen_right_points_reach_the_policy_in_every_trial(monkeypatch, capsys):
    runners = []
    real_make_source = placement_tracking.make_source

    def recording_make_source(policy_spec, world, seed):
        source = real_make_source(policy_spec, world, seed)
        runners.append(source.runner)
        return source

    monkeypatch.setattr(placement_tracking, "make_source", recording_make_source)
    placement_tracking.main([str(SHIPPED), "--trials", "1", "--freeze-right-points", "--calibration-scenes", "4"])
    out = json.loads(capsys.readouterr().out)
    assert out["right_points"]["edit"] == "frozen" and out["right_points"]["calibration_scenes"] == 24
    assert len(runners) == 3
    # three scenes at three heights, one I_r(0) as the LSTM got it: the calibration's mean
    torch = pytest.importorskip("torch")
    first = runners[0].right_points
    assert all(torch.equal(r.right_points, first) for r in runners[1:])
