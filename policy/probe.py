"""Which inputs a trained policy's next step depends on: a teacher-forced counterfactual.

Behaviour cloning can fit its data by carrying the motion it reads on (the "copycat"
problem): teacher-forced, J(t) and its history already tell most of J(t+1), and here they
even tell the bed height, because each height's path leaves the common start pose in its own
direction. In closed loop that history is the policy's own, so a policy that reads the bed
from J rather than from the images does one descent for every bed.

The probe asks the model directly. For demonstrations a and b at different bed heights it
runs the teacher-forced pass on a, then again with b's images (a's joints) and with b's
joints (a's images), and projects the change in the predicted step, ŷ(t) − J(t) over the
angles, on the demonstrated difference in step, ΔJ_b(t) − ΔJ_a(t), over windows of steps.
A share of 1 means that input alone moves the prediction by the whole demonstrated
difference. For the images 0 means the prediction ignores them (negative: it moves the other
way); for the joints the value a model ignoring them would get is reported beside it (see
:class:`WindowReliance`). Swapping both gives the teacher-forced fit of the difference.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict

from policy.data import SequenceDataset
from policy.model.sarnn import SARNN
from policy.exceptions import ProbeError

# window edges in steps: the start, the swing out, the approach, the descent, the stop and slide
DEFAULT_WINDOW_EDGES = (0, 10, 25, 40, 80, 130)
MAX_PAIRS = 12


class WindowReliance(BaseModel):
    """Mean shares over the probed pairs for steps ``[start_step, stop_step)`` (None: the
    demonstrations did not differ there). ``demonstrated_rms`` is the size of the difference
    the shares are of (RMS over steps and angles, normalised units): where it is tiny, as at
    the start, a share can be large without the prediction moving much. The step is measured
    from the J read, so swapping the joints moves it even for a model whose network ignores
    them: ``joints_if_ignored`` is the joints' share such a model gets (for the absolute head
    −⟨J_b − J_a, d⟩ / ⟨d, d⟩; for the change head 0; for the velocity head the read velocity's);
    a model that carries the read motion on gets toward 1."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    start_step: int
    stop_step: int
    demonstrated_rms: float
    images: float | None
    joints: float | None
    joints_if_ignored: float | None
    both: float | None


class RelianceReport(BaseModel):
    """What :func:`input_reliance` found."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pairs: int
    windows: tuple[WindowReliance, ...]




def _pairs(heights_cm: Sequence[float]) -> list[tuple[int, int]]:
    """Each sequence with the next one (cyclically) at another bed height, the first ``MAX_PAIRS``
    (ordered pairs: with two sequences, (0, 1) and (1, 0))."""
    count = len(heights_cm)
    pairs = []
    for a in range(count):
        b = next((j % count for j in range(a + 1, a + count) if heights_cm[j % count] != heights_cm[a]), None)
        if b is not None:
            pairs.append((a, b))
    if not pairs:
        raise ProbeError("the probe needs demonstrations at two or more bed heights")
    return pairs[:MAX_PAIRS]


@torch.no_grad()
def input_reliance(model: SARNN, dataset: SequenceDataset, heights_cm: Sequence[float],
                   window_edges: Sequence[int] = DEFAULT_WINDOW_EDGES) -> RelianceReport:
    """Shares of the demonstrated between-bed step difference that each input reproduces.

    Args:
        model: The policy (put in eval mode here).
        dataset: Its demonstrations, normalised with its bounds.
        heights_cm: Bed height of each sequence of ``dataset``.
        window_edges: Increasing step indices; each neighbouring pair is one window.
    """
    steps = dataset.joints.shape[1] - 1
    edges = list(window_edges)
    if len(edges) < 2 or edges != sorted(set(edges)) or edges[0] < 0 or edges[-1] > steps:
        raise ProbeError(f"window edges must increase within the {steps} predicted steps (0..{steps}), got {edges}")
    was_training = model.training
    model.eval()
    try:
        return _reliance(model, dataset, heights_cm, edges)
    finally:
        model.train(was_training)


def _reliance(model: SARNN, dataset: SequenceDataset, heights_cm: Sequence[float],
              window_edges: list[int]) -> RelianceReport:
    n = model.config.joints
    batches = {}

    def batch(i: int):
        if i not in batches:
            batches[i] = dataset.batch([i])
        return batches[i]

    def predicted_step(images_of: int, joints_of: int) -> np.ndarray:
        img, jnt = batch(images_of), batch(joints_of)
        out = model(img.images_left, img.image_right0, jnt.joints, decode_images=False)
        return (out.joints[0, :, :n] - jnt.joints[0, :, :n]).numpy()

    def demonstrated_step(i: int) -> np.ndarray:
        return (batch(i).next_joints[0, :, :n] - batch(i).joints[0, :, :n]).numpy()

    def prior_step(i: int) -> np.ndarray:
        # what the head's output is added to, as a step from the J read (zero for the absolute head)
        joints = batch(i).joints
        prior = model.joint_prior(joints, torch.cat([joints[:, :1], joints[:, :-1]], dim=1))
        if prior is None:
            return -joints[0, :, :n].numpy()
        return (prior[0, :, :n] - joints[0, :, :n]).numpy()

    shares = []  # per pair: [window][images, joints, both, joints if ignored, demonstrated rms]
    pairs = _pairs(heights_cm)
    for a, b in pairs:
        wanted = demonstrated_step(b) - demonstrated_step(a)
        base = predicted_step(a, a)
        ignored = prior_step(b) - prior_step(a)  # the joints swapped, the network's output unchanged
        changes = [predicted_step(b, a) - base, predicted_step(a, b) - base, predicted_step(b, b) - base, ignored]
        row = []
        for lo, hi in zip(window_edges[:-1], window_edges[1:]):
            d = wanted[lo:hi]
            size = float((d * d).sum())
            row.append([float((c[lo:hi] * d).sum()) / size if size > 0 else np.nan for c in changes]
                       + [float(np.sqrt(np.mean(d * d)))])
        shares.append(row)
    with warnings.catch_warnings():  # a window where no pair differs is all-NaN: reported as None
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(np.array(shares, dtype=float), axis=0)

    def value(x: float) -> float | None:
        return None if not np.isfinite(x) else round(float(x), 4)

    windows = tuple(WindowReliance(start_step=lo, stop_step=hi, demonstrated_rms=round(float(m[4]), 6),
                                   images=value(m[0]), joints=value(m[1]), both=value(m[2]),
                                   joints_if_ignored=value(m[3]))
                    for (lo, hi), m in zip(zip(window_edges[:-1], window_edges[1:]), mean))
    return RelianceReport(pairs=len(pairs), windows=windows)
