"""The palm term of the loss: the world's palm Jacobians (policy.kinematics) and the palm
error they turn an angle error into, checked against MuJoCo's own forward kinematics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.data import NormalisationBounds
from policy.kinematics import PalmKinematics, palm_sensitivity_cm
from policy.model import LossWeights, prediction_loss
from policy.model.sarnn import SarnnOutput
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD
from policy_support import one_torch_thread  # noqa: F401  (autouse fixture)


@pytest.fixture(scope="module")
def kinematics() -> PalmKinematics:
    return PalmKinematics()


def _poses(count: int, seed: int = 0) -> np.ndarray:
    """Arm poses about the initial one (±0.3 rad per joint)."""
    rng = np.random.default_rng(seed)
    return INITIAL_JOINT_ANGLES_RAD + rng.uniform(-0.3, 0.3, size=(count, 14))


def test_palm_jacobian_is_the_derivative_of_the_palm_positions_and_each_palm_moves_with_its_own_arm(kinematics):
    for pose in _poses(3):
        jacobian = kinematics.palm_jacobian_cm_per_rad(pose)
        step = 1e-6
        numeric = np.stack([(kinematics.palm_positions_cm(pose + step * e) - kinematics.palm_positions_cm(pose - step * e))
                            / (2 * step) for e in np.eye(14)], axis=1)
        np.testing.assert_allclose(jacobian, numeric, atol=1e-4)
        assert np.abs(jacobian[:3, :7]).max() > 10 and np.abs(jacobian[3:, 7:]).max() > 10  # cm per rad: tens
        assert not jacobian[:3, 7:].any() and not jacobian[3:, :7].any()


def test_sensitivity_scales_each_channel_by_its_normalisation_span(kinematics):
    poses = _poses(6).reshape(2, 3, 14)
    span = np.linspace(0.5, 2.0, 14)
    sensitivity = palm_sensitivity_cm(poses, span, kinematics)
    assert sensitivity.shape == (2, 3, 6, 14) and sensitivity.dtype == np.float32
    np.testing.assert_allclose(sensitivity[1, 2], kinematics.palm_jacobian_cm_per_rad(poses[1, 2]) * span, rtol=1e-5)
    with pytest.raises(ValueError, match="expected 14 angles"):
        palm_sensitivity_cm(poses[..., :7], span[:7], kinematics)


def _output(joints: torch.Tensor, joints_ahead: torch.Tensor | None = None) -> SarnnOutput:
    b, t = joints.shape[:2]
    points = torch.zeros(b, t, 5, 2)
    return SarnnOutput(joints=joints, points_left=points, points_predicted=points, points_right=points[:, 0],
                       images=None, sk_a=None, sk_b=None, state=(torch.zeros(1), torch.zeros(1)),
                       joints_ahead=joints_ahead)


def test_the_palm_term_is_the_palms_squared_displacement_in_cm2_the_angle_error_makes(kinematics):
    """A small angle error (≈1°) moved through MuJoCo's forward kinematics: the palm term
    equals the mean over both palms of |palm(predicted) − palm(target)|² — at J(t+1) and,
    averaged over the horizons, at a later horizon's own target state."""
    lo, hi = INITIAL_JOINT_ANGLES_RAD - 1.0, INITIAL_JOINT_ANGLES_RAD + 1.0
    bounds = NormalisationBounds(compensation_rad_per_nm=(0.0,) * 14, angle_min_rad=tuple(lo),
                                 angle_max_rad=tuple(hi), torque_min_nm=(-5.0,) * 14, torque_max_nm=(5.0,) * 14)
    targets = _poses(8, seed=1).reshape(2, 4, 14)
    target = torch.from_numpy(bounds.normalise(targets, np.zeros_like(targets)))
    rng = np.random.default_rng(2)
    error = torch.from_numpy(rng.normal(0.0, 0.01, size=(2, 4, 14)).astype(np.float32))  # 0.01 × 2 rad span
    predicted = target.clone()
    predicted[..., :14] += error
    sensitivity = torch.from_numpy(palm_sensitivity_cm(targets, hi - lo, kinematics))

    def displacement_cm2(steps: slice, err: torch.Tensor) -> float:
        moved = bounds.denormalise(target[:, steps] + torch.nn.functional.pad(err, (0, 14)))[0]
        pairs = [(kinematics.palm_positions_cm(p), kinematics.palm_positions_cm(q))
                 for p, q in zip(moved.reshape(-1, 14), targets[:, steps].reshape(-1, 14))]
        return float(np.mean([np.sum((p - q).reshape(2, 3) ** 2, axis=1).mean() for p, q in pairs]))

    only_palm = LossWeights(image=0.0, angle=0.0, torque=0.0, attention=0.0, palm=1.0)
    one_step = prediction_loss(_output(predicted), torch.zeros(1), target, only_palm, sensitivity)
    assert one_step.palm.item() == pytest.approx(displacement_cm2(slice(None), error), rel=0.02)
    assert one_step.palm.item() > 0.5  # about a centimetre: the term is not vanishing
    assert one_step.total.item() == pytest.approx(one_step.palm.item(), rel=1e-6)

    # horizon 2: J(t+1) exact, J(t+2) off by the error, judged at the target state t+2
    ahead = target[:, 1:].clone()
    ahead[..., :14] += error[:, 1:]
    ahead = torch.cat([ahead, target[:, -1:]], dim=1)[:, :, None]  # [B, T, 1, 28]; the last step has no t+2
    later = prediction_loss(_output(target, ahead), torch.zeros(1), target, only_palm, sensitivity)
    assert later.palm.item() == 0.0
    assert later.total.item() == pytest.approx(displacement_cm2(slice(1, None), error[:, 1:]), rel=0.02)

    # the term is optional, but weighing it without the map is an error, and weights are checked
    assert prediction_loss(_output(predicted), torch.zeros(1), target, LossWeights(image=0.0)).palm.item() == 0.0
    with pytest.raises(ValueError, match="palm sensitivity"):
        prediction_loss(_output(predicted), torch.zeros(1), target, only_palm)
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError):
            LossWeights(palm=bad)
