"""The training data (paper §IV-B): episodes → compensated, normalised 260-step sequences.

Processing, the same at training and at run time, one file a step:

* :mod:`~policy.data.compensation`: the left arm's joints 1, 4 and 6 get ``angle += c × torque``
  (c = 1/K of the hard-mode gains), the angle the controller was commanded to hold.
* :mod:`~policy.data.normalisation`: min-max bounds of angles and torques per joint to [0, 1],
  fitted on the training episodes and stored with the model; images ÷ 255.
* :mod:`~policy.data.dataset`: sequences of 260 steps in memory (longer episodes are cut,
  shorter ones are an error), the initial right image I_r(0) kept per episode, and batches;
  who drove each step (a policy or an operator) marks the steps HG-DAgger imitates.
* :mod:`~policy.data.augmentation`: on the inputs only (targets stay clean): colour jitter and
  pixel noise on the images, Gaussian noise on J.
* :mod:`~policy.data.relabel`: a rollout tagged ``relabel:<id>`` (``studio dagger``) keeps its own
  images and J as inputs; its J targets are episode ``<id>``'s, aligned to it.
* :mod:`~policy.data.selection` picks the library's episodes, :mod:`~policy.data.loading` reads
  them into a dataset.

``from policy.data import X`` gives each public name of these modules.
"""

from policy.data.augmentation import Augmentation, Augmenter
from policy.data.compensation import (
    COMPENSATED_LEFT_JOINTS,
    CompensationScheme,
    compensate_angles,
    compensation_coefficients_rad_per_nm,
)
from policy.data.dataset import (
    MIN_STEP_SCALE,
    POLICY_DRIVERS,
    SEQUENCE_STEPS,
    Batch,
    EpisodeLike,
    Imitate,
    SequenceDataset,
)
from policy.data.loading import load_dataset
from policy.data.normalisation import MIN_ANGLE_SPAN_RAD, MIN_TORQUE_SPAN_NM, NormalisationBounds, images_to_tensor
from policy.data.relabel import (
    RELABEL_ONLY_TAG,
    RELABEL_TAG_PREFIX,
    RELABEL_WINDOW_STEPS,
    aligned_target_steps,
    nearest_demonstrated_states,
    realigned,
    relabelled_by,
)
from policy.data.selection import EpisodeSelection, select_episodes

__all__ = [
    "COMPENSATED_LEFT_JOINTS",
    "MIN_ANGLE_SPAN_RAD",
    "MIN_STEP_SCALE",
    "MIN_TORQUE_SPAN_NM",
    "POLICY_DRIVERS",
    "RELABEL_ONLY_TAG",
    "RELABEL_TAG_PREFIX",
    "RELABEL_WINDOW_STEPS",
    "SEQUENCE_STEPS",
    "Augmentation",
    "Augmenter",
    "Batch",
    "CompensationScheme",
    "EpisodeLike",
    "EpisodeSelection",
    "Imitate",
    "NormalisationBounds",
    "SequenceDataset",
    "aligned_target_steps",
    "compensate_angles",
    "compensation_coefficients_rad_per_nm",
    "images_to_tensor",
    "load_dataset",
    "nearest_demonstrated_states",
    "realigned",
    "relabelled_by",
    "select_episodes",
]
