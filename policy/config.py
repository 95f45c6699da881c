"""The training run's boundary types: its configuration, the checkpoint's metadata and the
rows of its JSONL log (what the UI reads). Pydantic models, one place.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from policy.data import (
    SEQUENCE_STEPS,
    Augmentation,
    CompensationScheme,
    EpisodeSelection,
    Imitate,
    NormalisationBounds,
)
from policy.drive import DriveSettings
from policy.model.config import ModelConfig
from policy.model.sarnn import LossWeights

# /3: the joint head's steps are scaled per channel (the model's joint_step_scale buffer);
# /2: the joint head adds to a prior (ModelConfig.joint_prediction); /1 files predate it.
CHECKPOINT_FORMAT = "studio-policy/3"
BEST_CHECKPOINT = "best.pt"
LAST_CHECKPOINT = "last.pt"
LOG_FILE = "log.jsonl"
CONFIG_FILE = "config.json"


def snapshot_name(epoch: int) -> str:
    """File name of the snapshot kept after ``epoch`` (``snapshot_every``)."""
    return f"epoch_{epoch:04d}.pt"

#: Default epochs: 9 demos × 260 steps train in well under an hour on the 2-core CPU.
DEFAULT_EPOCHS = 400


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


class TrainConfig(BaseModel):
    """Everything that determines a training run.

    Every field says what it does in its ``description``: `studio train --list-settings` prints
    them, and `studio train --set PATH=VALUE` / ``--config FILE`` set them by these names (nested
    models by dotted paths, ``model.temperature``). What was measured with them is in
    docs/research/train-knobs.md.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: ModelConfig = Field(
        default=ModelConfig(),
        description="The architecture (model.kind: sknet or baseline). With init_checkpoint, that checkpoint's "
                    "architecture replaces it.")
    data_dir: str = Field(default="recordings", description="The episode library's data folder.")
    selection: EpisodeSelection = Field(default=EpisodeSelection(),
                                        description="Which episodes train and which validate.")
    epochs: int = Field(default=DEFAULT_EPOCHS, ge=1, le=1_000_000,
                        description="Passes over the training sequences (on a resume: the new total).")
    batch_size: int = Field(default=1, ge=1, le=1024, description="Sequences per optimiser step.")
    learning_rate: float = Field(default=2e-3, gt=0.0, le=1.0,
                                 description="Adam's step size at the start of the run.")
    lr_schedule: Literal["cosine", "constant"] = Field(
        default="cosine",
        description="cosine: the step size falls along a half cosine to lr_final_fraction of learning_rate at the "
                    "last epoch; constant: it stays at learning_rate.")
    lr_final_fraction: float = Field(default=0.02, gt=0.0, le=1.0,
                                     description="Where the cosine ends, as a fraction of learning_rate.")
    lr_schedule_epochs: int | None = Field(
        default=None, ge=1,
        description="Length of the cosine in epochs (null: epochs). A resume to a larger total keeps the first "
                    "run's length, so the rate stays at its final value instead of climbing back up.")
    grad_clip_norm: float | None = Field(default=1.0, gt=0.0,
                                         description="Largest gradient norm per step (null: no clipping).")
    joint_input_mix: float = Field(
        default=1.0, gt=0.0, le=1.0,
        description="alpha of EIPL's input_param: the LSTM reads alpha * J(t) + (1 - alpha) * its own previous "
                    "prediction, back-propagated through, so it learns from the kind of state its own commands "
                    "lead to (1: pure teacher forcing). Below 1 it needs the absolute joint head.")
    loss_weights: LossWeights = Field(default=LossWeights(),
                                      description="Weights of the terms of the training loss E.")
    relabel_correction_gain: float = Field(
        default=1.0, ge=0.0, le=10.0, allow_inf_nan=False,
        description="g of the relabelled rollouts' targets (studio dagger): the demonstrator's next step plus "
                    "(g - 1) * (its nearest state - the rollout's state), so the pull back to the demonstrated "
                    "path is g times as strong (1: as demonstrated). It applies to every relabelled rollout, "
                    "validation ones too, so validation losses of runs with different g are not comparable.")
    imitate: Imitate = Field(
        default="all",
        description="Which steps the loss learns from. all: every step. operator: HG-DAgger (Kelly et al. 2019), "
                    "only the steps an operator drove (the recorded driver is not a policy kind, sknet or "
                    "baseline): a policy rollout's own steps weigh 0 in every term (joints, image, attention), "
                    "though the model still runs over them. Demonstrations and relabelled rollouts count whole.")
    augmentation: Augmentation = Field(default=Augmentation(),
                                       description="Input-only augmentation, drawn anew per sequence and epoch.")
    sequence_steps: int = Field(default=SEQUENCE_STEPS, ge=2,
                                description="Steps per training sequence (each episode's first this many).")
    compensation: CompensationScheme = Field(
        default="paper",
        description="Which joints' angle input gets += torque / K_hard: paper = left j1, j4, j6; all = every "
                    "joint of both arms. With init_checkpoint, that checkpoint's scheme replaces it.")
    validate_every: int = Field(default=5, ge=1,
                                description="Compute the validation loss every this many epochs (and at the last).")
    snapshot_every: int = Field(
        default=50, ge=0,
        description="Also keep RUN_DIR/epoch_NNNN.pt every this many epochs (0: only best.pt and last.pt), to "
                    "choose among them by closed-loop evaluation (studio eval).")
    seed: int = Field(default=0, description="Seeds initialisation, shuffling and augmentation.")
    threads: int | None = Field(
        default=None, ge=1, le=256,
        description="CPU threads for torch (null: the faster of 1 and all cores, measured while training).")
    bf16_convolutions: bool = Field(
        default=True,
        description="Run the conv stacks and the image decoder in bfloat16 where the CPU has it (AMX/AVX-512); "
                    "the recurrent part stays float32.")
    init_checkpoint: str | None = Field(
        default=None,
        description="Start from this checkpoint's weights, normalisation bounds, architecture and compensation: "
                    "fine-tuning, e.g. on relabelled rollouts.")
    anchor_weight: float = Field(
        default=0.0, ge=0.0, le=1e6, allow_inf_nan=False,
        description="W of an L2 pull toward the start checkpoint's weights (L2-SP, Li et al. 2018): the training "
                    "loss gains W * sum((theta - theta_init)^2) over the model's parameters, so a fine-tune on new "
                    "data keeps what the start learnt elsewhere. Needs init_checkpoint; 0: no pull. The logged "
                    "losses leave it out (the log's anchor_drift_sq is the sum itself).")
    drive: DriveSettings | None = Field(
        default=None,
        description="The drive its checkpoints name, which studio eval and studio dagger use where not told "
                    "otherwise. null: the start's (a fine-tune's start checkpoint's, else the defaults). A drive "
                    "setting not given is the init checkpoint's.")

    @model_validator(mode="after")
    def _mixing_needs_the_absolute_head(self) -> "TrainConfig":
        if self.anchor_weight > 0.0 and self.init_checkpoint is None:
            raise ValueError("anchor_weight > 0 pulls toward a start checkpoint: give one with --init")
        if self.joint_input_mix < 1.0 and self.model.joint_prediction != "absolute":
            raise ValueError("joint_input_mix < 1 needs the absolute joint head "
                             f"(model.joint_prediction absolute), not {self.model.joint_prediction!r}")
        if self.drive is not None and self.drive.temporal_ensemble is not None and self.model.joint_horizon < 2:
            raise ValueError("a drive with temporal ensembling (drive.temporal_ensemble) needs a multi-step joint "
                             f"head (model.joint_horizon > 1); this model predicts {self.model.joint_horizon} step")
        channels = self.loss_weights.angle_channels
        if channels is not None and len(channels) != self.model.joints:
            raise ValueError(f"loss_weights.angle_channels needs {self.model.joints} weights (one per angle channel: "
                             f"left joints 1–7, then right), got {len(channels)}")
        return self


class AveragedSource(BaseModel):
    """One checkpoint of a weight average: where it was, its file hash, its weight."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    path: str
    sha256_16: str = Field(pattern=r"^[0-9a-f]{16}$")
    weight: float = Field(gt=0.0, le=1.0)


class CheckpointMetadata(BaseModel):
    """What a ``*.pt`` checkpoint says about itself, beside the weights.

    Attributes:
        format: ``studio-policy/3``.
        model: The architecture (rebuilds the network).
        bounds: Normalisation bounds and compensation of J.
        data_hash: SHA-256 of the training sequences (images, angles, torques).
        train_episode_ids, validation_episode_ids: The episodes used.
        sequence_steps: Steps per training sequence.
        software_version: ``studio.__version__`` that trained it.
        torch_version: The torch that trained it.
        epoch: Epochs completed when it was saved.
        train_loss: Training loss of that epoch.
        validation_loss: Validation loss of that epoch (None if not computed then).
        validation_source: ``validation`` (held-out episodes) or ``train`` (no validation
            episodes: the un-augmented training loss).
        train_config: The run's configuration.
        created: When it was saved (UTC).
        averaged_from: For a weight average (``studio average``), the checkpoints it
            averages and their weights; empty for a trained one.
        drive: How the policy is meant to be driven (:class:`policy.drive.DriveSettings`):
            `studio eval`, `studio dagger` and `python -m research.placement_tracking` take each drive
            option not given from it. A training names ``TrainConfig.drive`` where given, else
            a fine-tune (``--init``, and a resumed run) its start's; a weight average its
            sources' (which must agree); None: the defaults.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["studio-policy/3"] = CHECKPOINT_FORMAT
    model: ModelConfig
    bounds: NormalisationBounds
    data_hash: str
    train_episode_ids: tuple[str, ...]
    validation_episode_ids: tuple[str, ...] = ()
    sequence_steps: int
    software_version: str
    torch_version: str
    epoch: int
    train_loss: float
    validation_loss: float | None = None
    validation_source: Literal["validation", "train"] = "validation"
    train_config: TrainConfig
    created: datetime = Field(default_factory=utc_now)
    averaged_from: tuple[AveragedSource, ...] = ()
    drive: DriveSettings | None = None


class EpochLogRow(BaseModel):
    """One line of ``log.jsonl``: appended after every epoch.

    Attributes:
        epoch: Epochs completed (1-based).
        epochs: Planned epochs.
        train_loss: Mean training loss E over the epoch (augmented inputs).
        train_image_loss, train_joint_loss, train_attention_loss: Its terms (unweighted;
            joint = MSE over all 28 channels).
        train_angle_loss, train_torque_loss: The joint MSE over angles and over torques.
        validation_loss: E on the validation sequences (None on epochs without validation).
        validation_source: Which sequences ``validation_loss`` was measured on: ``validation``
            (held out), or ``train`` (no validation set: the training sequences, un-augmented).
        validation_joint_loss, validation_angle_loss: Its joint and angle terms.
        train_palm_loss_cm2, validation_palm_loss_cm2: The palm term (mean squared palm
            displacement, cm²) when the run weighs it (``loss_weights.palm``), else None.
        train_placement_loss_cm2, validation_placement_loss_cm2: The placement readout's
            squared error (cm², dyaw in degrees) when the run weighs it
            (``loss_weights.placement``).
        anchor_drift_sq: Σ (θ − θ_init)² over the model's parameters at the epoch's end, when
            the run pulls toward its start checkpoint (``anchor_weight``), else None.
        best: This epoch's checkpoint became ``best.pt``.
        epoch_s: Wall time of the epoch (training + validation).
        elapsed_s: Wall time since the run (or its resumption) started, summed over epochs.
        eta_s: Estimated seconds to the last epoch.
        threads: CPU threads the epoch trained with.
        time: When the epoch finished (UTC).
    """

    model_config = ConfigDict(extra="forbid")

    epoch: int
    epochs: int
    train_loss: float
    train_image_loss: float
    train_joint_loss: float
    train_attention_loss: float
    train_angle_loss: float | None = None
    train_torque_loss: float | None = None
    validation_loss: float | None = None
    validation_source: Literal["validation", "train"] | None = None
    validation_joint_loss: float | None = None
    validation_angle_loss: float | None = None
    train_palm_loss_cm2: float | None = None
    validation_palm_loss_cm2: float | None = None
    train_placement_loss_cm2: float | None = None
    validation_placement_loss_cm2: float | None = None
    anchor_drift_sq: float | None = None
    best: bool = False
    epoch_s: float
    elapsed_s: float
    eta_s: float
    threads: int | None = None
    time: datetime = Field(default_factory=utc_now)
