"""Training on a CPU: full-sequence teacher forcing, encoders batched over all steps.

A run folder holds::

    RUN_DIR/
        config.json    the TrainConfig
        log.jsonl      one EpochLogRow per epoch (the UI tails it)
        best.pt        the checkpoint of the best validation loss so far
        last.pt        the latest epoch, with optimiser and random states (for studio train --resume)
        epoch_NNNN.pt  snapshots every ``snapshot_every`` epochs (50 by default)

Why it is fast: with teacher forcing the conv stacks never see the LSTM state, so
:meth:`policy.model.sarnn.SARNN.forward` runs them over all B×T images at once (channels-last,
bfloat16 where the CPU has it), only the small LSTM steps through time (``nn.LSTM`` over the
whole sequence), and the image decoder runs batched after it.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from pydantic import ValidationError

from policy.checkpoint import load_checkpoint, save_checkpoint
from policy.config import (
    BEST_CHECKPOINT,
    CONFIG_FILE,
    LAST_CHECKPOINT,
    LOG_FILE,
    CheckpointMetadata,
    EpochLogRow,
    TrainConfig,
    snapshot_name,
)
from policy.data import Augmenter, SequenceDataset, images_to_tensor, load_dataset, select_episodes
from policy.device import autocast
from policy.distributed import SINGLE, Ranks
from policy.drive import DriveSettings
from policy.exceptions import CheckpointError, EmptySelection, MismatchedEpisodes, RunDirError
from policy.model import cpu
from policy.model.sarnn import (
    PLACEMENT_READOUT_LR_FACTOR,
    POINT_SKIP_LR_FACTOR,
    SARNN,
    LossTerms,
    PlacementReadout,
    prediction_loss,
)


@dataclass
class EpochLosses:
    """Mean loss terms over an epoch's sequences."""

    total: float
    image: float
    joint: float
    angle: float
    torque: float
    attention: float
    palm: float
    placement: float

    @classmethod
    def mean(cls, terms: list[tuple[LossTerms, float]]) -> "EpochLosses":
        n = sum(count for _, count in terms)
        return cls(*(sum(float(getattr(t, name)) * count for t, count in terms) / n for name in _TERMS))


_TERMS = ("total", "image", "joint", "angle", "torque", "attention", "palm", "placement")


@dataclass
class TrainResult:
    """What a finished (or resumed and finished) run produced."""

    run_dir: Path
    best_checkpoint: Path
    last_checkpoint: Path
    epochs: int
    best_epoch: int
    best_validation_loss: float
    #: ``validation`` (held-out episodes) or ``train``: with no validation episodes the "best" loss
    #: is the training loss (un-augmented), and says so
    validation_source: str = "validation"


def configure_threads(threads: int | None) -> int:
    """Use ``threads`` CPU threads for torch (all cores when None); returns the number."""
    n = threads or os.cpu_count() or 1
    torch.set_num_threads(n)
    return n


class ThreadChooser:
    """Picks the faster of one thread and all cores from measured epoch times.

    On a machine whose cores are shared with other work, all-core OpenMP regions stall
    whenever one of their threads is descheduled, and one thread can be twice as fast; on
    an idle machine all cores win. So the first epochs try both (the very first epoch is a
    warm-up and not counted), the faster one is used, and the other is re-tried every
    ``probe_every`` epochs in case the load changed. Results do not depend on the choice
    beyond floating-point rounding.

    Args:
        fixed: Always use this many threads (no probing).
        probe_every: Epochs between re-tries of the slower setting.
    """

    def __init__(self, fixed: int | None = None, probe_every: int = 25) -> None:
        cores = os.cpu_count() or 1
        self.candidates = [fixed] if fixed else sorted({cores, 1}, reverse=True)
        self.probe_every = probe_every
        self.seconds: dict[int, float] = {}
        self._epochs = 0
        self._warm = False
        self.current = self.candidates[0]

    def choose(self) -> int:
        """The thread count for the next epoch (and sets it)."""
        untried = [c for c in self.candidates if c not in self.seconds]
        if untried:
            self.current = untried[0]
        else:
            best = min(self.candidates, key=self.seconds.__getitem__)
            others = [c for c in self.candidates if c != best]
            probing = others and self._epochs % self.probe_every == self.probe_every - 1
            self.current = others[0] if probing else best
        torch.set_num_threads(self.current)
        return self.current

    def record(self, seconds: float) -> None:
        """The training time of the epoch just run with :attr:`current` threads."""
        if not self._warm:  # one-time costs (kernel set-up, first touch of memory) skew the first epoch
            self._warm = True
            return
        previous = self.seconds.get(self.current)
        # a light average: follow the load, but not one noisy epoch
        self.seconds[self.current] = seconds if previous is None else 0.5 * previous + 0.5 * seconds
        self._epochs += 1


class Trainer:
    """One training run over in-memory datasets.

    Args:
        config: The run's configuration.
        train_set: Training sequences (their bounds normalise everything).
        validation_set: Held-out sequences with the training bounds, or None: then the
            un-augmented training loss stands in for validation.
        ranks: Which of several data-parallel processes this is.
        device: Where the model trains (:func:`policy.device.resolve_device`). The data stay
            in memory on the CPU, each batch is drawn and augmented there and moved; on a GPU
            the forward pass runs under :func:`policy.device.autocast`, the loss in float32.

    With ``config.imitate`` ``operator`` (HG-DAgger) the loss weighs only the steps no policy
    drove (:attr:`SequenceDataset.imitated`; see :func:`prediction_loss`'s ``step_weights``),
    training and validation alike; a batch with none is skipped (no optimiser step), and the
    epoch's losses are means over the imitated steps.

    Raises:
        EmptySelection: ``imitate`` is ``operator`` and the training (or validation) sequences
            have no step an operator drove.
    """

    def __init__(self, config: TrainConfig, train_set: SequenceDataset,
                 validation_set: SequenceDataset | None = None, ranks: Ranks = SINGLE,
                 device: torch.device | str = "cpu") -> None:
        if config.model.image_size_px != train_set.image_size_px:
            config = config.model_copy(update={"model": config.model.model_copy(
                update={"image_size_px": train_set.image_size_px})})
        if config.imitate == "operator":
            for name, dataset in (("training", train_set), ("validation", validation_set)):
                if dataset is not None and not bool(dataset.imitated[:, 1:].any()):
                    raise EmptySelection(
                        f"imitate=operator: no step of the {len(dataset)} {name} episode(s) was driven by an operator "
                        "(every one by a policy); select rollouts with takeovers (--tag takeover) or demonstrations")
        if ranks.distributed and config.imitate == "operator":
            raise ValueError("imitate=operator trains in one process: its loss is a mean over the operator's "
                             "steps, which the processes' shares of a batch do not split evenly")
        if ranks.world_size > config.batch_size:
            raise ValueError(f"batch_size {config.batch_size} with {ranks.world_size} processes: each process "
                             f"needs a sequence of every batch (--set batch_size={ranks.world_size} or more)")
        self.config = config
        self.train_set = train_set
        self.validation_set = validation_set
        #: which of the data-parallel processes this is (:mod:`policy.distributed`)
        self.ranks = ranks
        self.device = torch.device(device)
        #: the drive its checkpoints name (:attr:`CheckpointMetadata.drive`): the config's, else a fine-tune's start's
        self.drive: DriveSettings | None = None
        torch.manual_seed(config.seed)
        self.model = SARNN(config.model)
        if config.model.joint_prediction != "absolute":
            self.model.joint_step_scale.copy_(train_set.step_scale())
        # the CPU's own bf16 convolutions (a GPU has autocast instead)
        self.model.bf16_convolutions = (config.bf16_convolutions and self.device.type == "cpu"
                                        and cpu.bf16_supported())
        self.input_dtype = torch.bfloat16 if self.model.bf16_convolutions else torch.float32
        self.model.to(self.device)
        #: with ``loss_weights.placement`` > 0, the placement readout trained beside the model
        self.placement_readout = (PlacementReadout(config.model.hidden_size).to(self.device)
                                  if config.loss_weights.placement > 0.0 else None)
        skip = self.model.point_skip
        skip_ids = {id(p) for p in skip.parameters()} if skip is not None else set()
        groups = [{"params": [p for p in self.model.parameters() if id(p) not in skip_ids], "lr_factor": 1.0}]
        if skip is not None:
            groups.append({"params": list(skip.parameters()), "lr_factor": POINT_SKIP_LR_FACTOR})
        if self.placement_readout is not None:
            groups.append({"params": list(self.placement_readout.parameters()),
                           "lr_factor": PLACEMENT_READOUT_LR_FACTOR})
        self.optimizer = torch.optim.Adam(groups, lr=config.learning_rate)
        # the forward pass: the model itself, or (several processes) DistributedDataParallel around it,
        # which averages the gradients over the processes in backward (a readout beside it: by hand)
        self.network: torch.nn.Module = self.model
        if ranks.distributed:
            self.network = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.augmenter = Augmenter(config.augmentation, self.generator)
        #: ``[2K]`` how I_r(0)'s points move per cm of the mannequin along the body (for
        #: ``augmentation.right_dx_noise_cm``; refitted after every epoch, as the points move)
        self.right_dx_direction: torch.Tensor | None = None
        self._refit_right_view()
        if config.loss_weights.palm > 0.0:
            for dataset in (train_set, validation_set):
                if dataset is not None:
                    dataset.compute_palm_sensitivity()
        #: (parameter, its start value) pairs the loss pulls toward (``anchor_weight``; see ``set_anchor``)
        self.anchor: list[tuple[torch.nn.Parameter, torch.Tensor]] = []
        self.epoch = 0
        self.best_validation = math.inf
        self.best_epoch = 0

    def set_anchor(self, state_dict: dict) -> None:
        """Pull the model's parameters toward ``state_dict``'s values (the start checkpoint's)."""
        self.anchor = [(p, state_dict[name].detach().clone().to(p.device, p.dtype))
                       for name, p in self.model.named_parameters()]

    def _anchor_drift(self) -> torch.Tensor:
        """Σ (θ − θ_anchor)² over the anchored parameters, differentiable (0 with no anchor)."""
        drift = torch.zeros((), device=self.device)
        for p, start in self.anchor:
            drift = drift + (p - start).pow(2).sum()
        return drift

    def anchor_drift_sq(self) -> float:
        """How far the weights are from the anchor now: Σ (θ − θ_anchor)²."""
        with torch.no_grad():
            return float(self._anchor_drift())

    def _parameters(self) -> list[torch.nn.Parameter]:
        """What the optimiser steps: the model's weights (and the placement readout's)."""
        return [p for group in self.optimizer.param_groups for p in group["params"]]

    def step_weights(self, batch) -> torch.Tensor | None:
        """``[B, T-1]`` the weight of each target step: 1 where no policy drove it, else 0, when
        the run imitates the operator only; None (every step alike) when it imitates all."""
        if self.config.imitate == "all":
            return None
        return batch.next_imitated.to(torch.float32)

    def _loss(self, output, batch, step_weights: torch.Tensor | None = None) -> LossTerms:
        readout = self.placement_readout
        return prediction_loss(output, batch.next_images, batch.next_joints, self.config.loss_weights,
                               batch.next_palm_sensitivity,
                               placement_predicted=readout(output.hidden) if readout is not None else None,
                               placement_cm=batch.placement_cm if readout is not None else None,
                               step_weights=step_weights)

    # ------------------------------------------------------------- stepping
    def learning_rate(self, epoch: int) -> float:
        """Step size for the epoch that follows ``epoch`` completed ones (see ``lr_schedule``)."""
        cfg = self.config
        length = cfg.lr_schedule_epochs or cfg.epochs
        if cfg.lr_schedule == "constant" or length <= 1:
            return cfg.learning_rate
        progress = min(epoch / (length - 1), 1.0)
        low = cfg.learning_rate * cfg.lr_final_fraction
        return low + (cfg.learning_rate - low) * 0.5 * (1.0 + math.cos(math.pi * progress))

    def train_epoch(self, on_step: Callable[[int, int], None] | None = None) -> EpochLosses:
        """One pass over the training sequences in shuffled batches; ``on_step(step, steps)`` after
        each optimiser step (1-based, of this epoch's)."""
        self.model.train()
        cfg = self.config
        if cfg.anchor_weight > 0.0 and not self.anchor:
            raise ValueError("anchor_weight > 0 needs the weights to pull toward: call set_anchor first")
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate(self.epoch) * group.get("lr_factor", 1.0)
        order = torch.randperm(len(self.train_set), generator=self.generator).tolist()
        terms: list[tuple[LossTerms, int]] = []
        steps = math.ceil(len(order) / cfg.batch_size)
        for step, start in enumerate(range(0, len(order), cfg.batch_size), start=1):
            chunk = order[start:start + cfg.batch_size]
            # every process draws and augments the whole batch alike (one generator, one seed), then
            # trains on its share of the rows, its loss scaled by that share: the processes' gradients,
            # averaged, are the whole batch's (one process: its share is the batch, the scale 1)
            batch = self.train_set.batch(chunk, self.augmenter, self.input_dtype).to(self.device)
            weights = self.step_weights(batch)
            if weights is not None and not bool(weights.any()):  # only a policy's steps: nothing to imitate
                if on_step is not None:
                    on_step(step, steps)
                continue
            points_right = self._shifted_right_points(batch.image_right0)
            rows, share = self.ranks.share(len(chunk)), 1.0
            if self.ranks.distributed:
                share = len(rows) * self.ranks.world_size / len(chunk)
                rows = rows or [0]  # a short last batch: a row at weight 0, so this process joins the average
                batch = batch.rows(rows)
                points_right = points_right[rows] if points_right is not None else None
            with autocast(self.device):
                output = self.network(batch.images_left, batch.image_right0 if points_right is None else None,
                                      batch.joints, prior_joints=batch.prior_joints,
                                      joint_input_mix=cfg.joint_input_mix, points_right=points_right)
            loss = self._loss(output, batch, weights)
            total = loss.total * share
            if cfg.anchor_weight > 0.0:
                total = total + cfg.anchor_weight * self._anchor_drift()
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            if self.ranks.distributed and self.placement_readout is not None:
                self._average_gradients(self.placement_readout.parameters())
            if cfg.grad_clip_norm is not None:
                torch.nn.utils.clip_grad_norm_(self._parameters(), cfg.grad_clip_norm)
            self.optimizer.step()
            count = len(chunk) if weights is None else int(weights.sum())
            terms.append((_detached(loss), count * share / self.ranks.world_size))
            if on_step is not None:
                on_step(step, steps)
        self._refit_right_view()
        self.epoch += 1
        return self._epoch_losses(terms)

    def _epoch_losses(self, terms: list[tuple[LossTerms, float]]) -> EpochLosses:
        """The epoch's mean losses over every process's rows (each process: its rows' share)."""
        if not self.ranks.distributed:
            return EpochLosses.mean(terms)
        sums = torch.zeros(len(_TERMS) + 1, dtype=torch.float64, device=self.device)
        for loss, count in terms:
            sums[:-1] += torch.tensor([float(getattr(loss, name)) for name in _TERMS], dtype=torch.float64) * count
            sums[-1] += count
        self.ranks.all_reduce_sum(sums)
        return EpochLosses(*(float(v) / float(sums[-1]) for v in sums[:-1]))

    def _average_gradients(self, parameters) -> None:
        for p in parameters:
            if p.grad is not None:
                self.ranks.all_reduce_sum(p.grad).div_(self.ranks.world_size)

    def _refit_right_view(self) -> None:
        """Refit the right-point standardisation (if the model has it) to the clean I_r(0), and
        the along-body direction of the right points (if ``right_dx_noise_cm`` asks for it)."""
        if self.config.model.right_point_norm:
            self.model.fit_right_point_norm(images_to_tensor(self.train_set.images_right0).to(self.device))
        if self.config.augmentation.right_dx_noise_cm > 0.0:
            with torch.no_grad():
                points = self.model.attention_points(
                    images_to_tensor(self.train_set.images_right0).to(self.device), right=True)
            self.right_dx_direction = fit_dx_direction(points.reshape(len(points), -1).float(),
                                                       self.train_set.placement_cm)

    def _shifted_right_points(self, image_right0: torch.Tensor) -> torch.Tensor | None:
        """I_r(0)'s points, each sequence's shifted along :attr:`right_dx_direction` by a Gaussian
        ``right_dx_noise_cm`` (None without that augmentation: the model computes them itself)."""
        sigma_cm = self.config.augmentation.right_dx_noise_cm
        if sigma_cm <= 0.0 or self.right_dx_direction is None:
            return None
        points = self.model.attention_points(image_right0, right=True)  # [B, K, 2], the gradient flows
        shift_cm = (sigma_cm * torch.randn(len(points), generator=self.generator)).to(points.device)
        return points + (shift_cm[:, None] * self.right_dx_direction).reshape(points.shape).to(points.dtype)

    @torch.no_grad()
    def evaluate(self, dataset: SequenceDataset) -> EpochLosses:
        """The loss on clean inputs (no augmentation, no gradients)."""
        self.model.eval()
        terms = []
        for start in range(0, len(dataset), self.config.batch_size):
            chunk = list(range(start, min(start + self.config.batch_size, len(dataset))))
            batch = dataset.batch(chunk, None, self.input_dtype).to(self.device)
            weights = self.step_weights(batch)
            if weights is not None and not bool(weights.any()):
                continue
            with autocast(self.device):
                output = self.model(batch.images_left, batch.image_right0, batch.joints)
            terms.append((self._loss(output, batch, weights), len(chunk) if weights is None else int(weights.sum())))
        return EpochLosses.mean(terms)

    def validation_loss(self) -> EpochLosses:
        return self.evaluate(self.validation_set if self.validation_set is not None else self.train_set)

    # ---------------------------------------------------------- checkpoints
    def metadata(self, train_loss: float, validation_loss: float | None) -> CheckpointMetadata:
        from studio import __version__

        return CheckpointMetadata(
            model=self.config.model, bounds=self.train_set.bounds, data_hash=self.train_set.data_hash,
            train_episode_ids=tuple(self.train_set.episode_ids),
            validation_episode_ids=tuple(self.validation_set.episode_ids) if self.validation_set else (),
            sequence_steps=self.train_set.sequence_steps, software_version=__version__,
            torch_version=torch.__version__, epoch=self.epoch, train_loss=train_loss,
            validation_loss=validation_loss,
            validation_source="validation" if self.validation_set is not None else "train",
            train_config=self.config, drive=self.drive)

    def resume_state(self, elapsed_s: float) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "generator": self.generator.get_state(),
                "torch_rng": torch.get_rng_state(), "epoch": self.epoch,
                "best_validation": self.best_validation, "best_epoch": self.best_epoch, "elapsed_s": elapsed_s,
                "placement_readout": (self.placement_readout.state_dict()
                                      if self.placement_readout is not None else None)}

    def restore(self, state_dict: dict, resume: dict) -> float:
        """Continue from a ``last.pt``; returns the wall time the run had used."""
        self.model.load_state_dict(state_dict)
        if self.placement_readout is not None:
            self.placement_readout.load_state_dict(resume["placement_readout"])
        self.optimizer.load_state_dict(resume["optimizer"])
        self.generator.set_state(resume["generator"])
        torch.set_rng_state(resume["torch_rng"])
        self.epoch = int(resume["epoch"])
        self.best_validation = float(resume["best_validation"])
        self.best_epoch = int(resume["best_epoch"])
        return float(resume.get("elapsed_s", 0.0))


def fit_dx_direction(points: torch.Tensor, placement_cm: torch.Tensor) -> torch.Tensor:
    """Per cm of the mannequin along the body, how far the points move: ``points`` ``[N, P]``
    fitted by least squares on ``[1, dx, dy, dyaw]`` (``placement_cm`` ``[N, 3]``: cm, cm, °);
    the dx column, ``[P]``.

    Raises:
        MismatchedEpisodes: Too few episodes, or their placement along the body does not vary
            (no recorded placement), so there is no direction to fit.
    """
    n = len(points)
    spread_cm = float(placement_cm[:, 0].std()) if n > 1 else 0.0
    if n < 5 or spread_cm < 1e-3:
        raise MismatchedEpisodes("augmentation.right_dx_noise_cm needs episodes whose mannequin lay at "
                                 "different places along the body (their metadata's placement_dx_m); "
                                 f"{n} episode(s), dx spread {spread_cm:.3g} cm")
    design = torch.cat([torch.ones(n, 1), placement_cm.float().cpu()], dim=1).double()
    # the least-squares solution's dx row, pinv(design)[1] @ points: the design is on the CPU, the
    # points where the model is (the product stays there)
    dx_row = torch.linalg.pinv(design)[1].to(points.device)
    return (dx_row @ points.double()).float()


def _detached(loss: LossTerms) -> LossTerms:
    return LossTerms(total=loss.total.detach(), image=loss.image.detach(), joint=loss.joint.detach(),
                     angle=loss.angle.detach(), torque=loss.torque.detach(), attention=loss.attention.detach(),
                     palm=loss.palm.detach(), placement=loss.placement.detach())


def _resumed_config(saved: TrainConfig, epochs: int) -> TrainConfig:
    """The saved run's configuration with the new epoch total. The learning-rate schedule
    keeps its first length, and a run saved before schedules existed stays constant."""
    update: dict = {"epochs": epochs}
    if "lr_schedule" not in saved.model_fields_set:
        update["lr_schedule"] = "constant"
    if saved.lr_schedule_epochs is None:
        update["lr_schedule_epochs"] = saved.epochs
    return saved.model_copy(update=update)


def _initialised_config(config: TrainConfig, init) -> TrainConfig:
    """``config`` with the init checkpoint's architecture and compensation (its bounds carry
    them), validated again as a whole.

    Raises:
        CheckpointError: The checkpoint's architecture does not go with the other settings.
    """
    try:
        return TrainConfig.model_validate({**config.model_dump(), "model": init.model.model_dump(),
                                           "compensation": init.train_config.compensation})
    except ValidationError as exc:
        message = exc.errors()[0]["msg"].removeprefix("Value error, ")
        raise CheckpointError(f"cannot start from {config.init_checkpoint}: {message}") from None


def train(config: TrainConfig, run_dir: str | os.PathLike, resume: bool = False,
          on_epoch: Callable[[EpochLogRow], None] | None = None, library=None,
          on_step: Callable[[int, int], None] | None = None, ranks: Ranks = SINGLE,
          device: torch.device | str = "cpu") -> TrainResult:
    """Train (or resume training) into ``run_dir``.

    Args:
        config: The run's configuration (on resume, only ``epochs`` is taken from it: the
            rest comes from the run folder).
        run_dir: The run folder (created).
        resume: Continue the run in ``run_dir`` from its ``last.pt``.
        on_epoch: Called with each epoch's log row (progress bars, job streams).
        on_step: Called as ``on_step(step, steps)`` after each optimiser step of an epoch.
        library: An open :class:`~studio.episodes.EpisodeLibrary` (opened from
            ``config.data_dir`` when None).
        ranks: Which of several data-parallel processes this is (:mod:`policy.distributed`):
            only rank 0 writes the run folder and calls ``on_epoch``.
        device: Where to train (:func:`policy.device.resolve_device`); not part of the run's
            settings: a run resumes on whichever device is given then, and its checkpoints
            load on any.

    Raises:
        RunDirError: ``run_dir`` holds a run and ``resume`` is False, or it cannot be resumed.
        EmptySelection, MismatchedEpisodes: The episodes cannot make a dataset.
    """
    run_dir = Path(run_dir)
    last_path, best_path = run_dir / LAST_CHECKPOINT, run_dir / BEST_CHECKPOINT
    previous = None
    if resume:
        if not last_path.is_file():
            raise RunDirError(f"nothing to resume in {run_dir}: no {LAST_CHECKPOINT} (start a run with --out)")
        previous = load_checkpoint(last_path)
        config = _resumed_config(previous.metadata.train_config, config.epochs)
    elif last_path.exists() or best_path.exists():
        raise RunDirError(f"{run_dir} holds a training run already; pass --resume to continue it "
                          "or choose another --out")
    ranks.barrier()  # every process has looked at the run folder before rank 0 writes in it
    init = None
    if previous is None and config.init_checkpoint is not None:
        init = load_checkpoint(config.init_checkpoint)
        config = _initialised_config(config, init.metadata)
    anchor = None  # what anchor_weight pulls toward: the start checkpoint, on a resumed run too
    if config.anchor_weight > 0.0:
        try:
            anchor = init or load_checkpoint(config.init_checkpoint)
        except CheckpointError as exc:
            raise RunDirError(f"cannot resume {run_dir}: its anchor_weight pulls toward its start checkpoint, "
                              f"and {exc}") from None
    own_library = library is None
    if own_library:
        from studio.episodes import EpisodeLibrary

        library = EpisodeLibrary(config.data_dir, create=False)  # a mistyped --data is refused, not made
    try:
        if previous is not None:
            meta = previous.metadata
            train_summaries = [library.get(i) for i in meta.train_episode_ids]
            validation_summaries = [library.get(i) for i in meta.validation_episode_ids]
        else:
            train_summaries, validation_summaries = select_episodes(library, config.selection)
        start = previous or init  # a resumed run, or the checkpoint it starts from: its bounds
        bounds = start.metadata.bounds if start is not None else None
        train_set = load_dataset(library, train_summaries, bounds=bounds, sequence_steps=config.sequence_steps,
                                 compensation=config.compensation, correction_gain=config.relabel_correction_gain)
        validation_set = (load_dataset(library, validation_summaries, bounds=train_set.bounds,
                                       sequence_steps=config.sequence_steps,
                                       correction_gain=config.relabel_correction_gain)
                          if validation_summaries else None)
    finally:
        if own_library:
            library.close()
    if previous is not None and previous.metadata.data_hash != train_set.data_hash:
        raise RunDirError(f"cannot resume {run_dir}: its training episodes changed since (data hash "
                          f"{previous.metadata.data_hash[:12]} then, {train_set.data_hash[:12]} now)")
    try:
        trainer = Trainer(config, train_set, validation_set, ranks=ranks, device=device)
    except ValueError as exc:
        raise RunDirError(str(exc)) from None
    # the drive asked for, else the start's: a fine-tune is driven as its start
    trainer.drive = config.drive if config.drive is not None else start.metadata.drive if start is not None else None
    elapsed = trainer.restore(previous.state_dict, previous.resume) if previous is not None else 0.0
    if init is not None:
        trainer.model.load_state_dict(init.state_dict)
    if init is not None or previous is not None:
        trainer._refit_right_view()  # to the weights loaded, on this data, as every epoch will
    if anchor is not None:
        trainer.set_anchor(anchor.state_dict)
    if ranks.main:
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunDirError(f"--out {run_dir}: cannot make the run folder ({exc.strerror or exc})") from exc
        (run_dir / CONFIG_FILE).write_text(trainer.config.model_dump_json(indent=2) + "\n")
    run_epochs(trainer, run_dir, elapsed, on_epoch if ranks.main else None, on_step if ranks.main else None)
    return TrainResult(run_dir=run_dir, best_checkpoint=best_path, last_checkpoint=last_path,
                       epochs=trainer.epoch, best_epoch=trainer.best_epoch,
                       best_validation_loss=trainer.best_validation,
                       validation_source="validation" if trainer.validation_set is not None else "train")


def run_epochs(trainer: Trainer, run_dir: Path, elapsed_s: float = 0.0,
               on_epoch: Callable[[EpochLogRow], None] | None = None,
               on_step: Callable[[int, int], None] | None = None) -> None:
    """Epochs until ``trainer.config.epochs``: log, keep the best checkpoint, save ``last.pt``
    (``on_epoch`` with each row, ``on_step`` as :meth:`Trainer.train_epoch` takes it)."""
    cfg = trainer.config
    session_times: list[float] = []
    threads = ThreadChooser(fixed=cfg.threads)
    if not trainer.ranks.main:  # the other processes train, and leave the run folder to rank 0
        while trainer.epoch < cfg.epochs:
            threads.choose()
            started = time.perf_counter()
            trainer.train_epoch(on_step)
            threads.record(time.perf_counter() - started)
        return
    with open(run_dir / LOG_FILE, "a", encoding="utf-8") as log:
        while trainer.epoch < cfg.epochs:
            started = time.perf_counter()
            threads.choose()
            losses = trainer.train_epoch(on_step)
            threads.record(time.perf_counter() - started)
            validation = None
            if trainer.epoch % cfg.validate_every == 0 or trainer.epoch == cfg.epochs:
                validation = trainer.validation_loss()
            best = validation is not None and validation.total < trainer.best_validation
            if best:
                trainer.best_validation, trainer.best_epoch = validation.total, trainer.epoch
                save_checkpoint(run_dir / BEST_CHECKPOINT, trainer.model,
                                trainer.metadata(losses.total, validation.total))
            epoch_s = time.perf_counter() - started
            session_times.append(epoch_s)
            elapsed_s += epoch_s
            metadata = trainer.metadata(losses.total, validation.total if validation else None)
            save_checkpoint(run_dir / LAST_CHECKPOINT, trainer.model, metadata, resume=trainer.resume_state(elapsed_s))
            if cfg.snapshot_every and trainer.epoch % cfg.snapshot_every == 0:
                save_checkpoint(run_dir / snapshot_name(trainer.epoch), trainer.model, metadata)
            recent = session_times[-10:]
            row = EpochLogRow(
                epoch=trainer.epoch, epochs=cfg.epochs, train_loss=losses.total, train_image_loss=losses.image,
                train_joint_loss=losses.joint, train_attention_loss=losses.attention,
                train_angle_loss=losses.angle, train_torque_loss=losses.torque,
                train_palm_loss_cm2=losses.palm if cfg.loss_weights.palm > 0.0 else None,
                validation_loss=validation.total if validation else None,
                validation_source=(None if validation is None
                                   else "validation" if trainer.validation_set is not None else "train"),
                validation_joint_loss=validation.joint if validation else None,
                validation_angle_loss=validation.angle if validation else None,
                validation_palm_loss_cm2=validation.palm if validation and cfg.loss_weights.palm > 0.0 else None,
                train_placement_loss_cm2=losses.placement if cfg.loss_weights.placement > 0.0 else None,
                validation_placement_loss_cm2=(validation.placement
                                               if validation and cfg.loss_weights.placement > 0.0 else None),
                anchor_drift_sq=trainer.anchor_drift_sq() if trainer.anchor else None,
                best=best,
                epoch_s=epoch_s, elapsed_s=elapsed_s, eta_s=(cfg.epochs - trainer.epoch) * sum(recent) / len(recent),
                threads=threads.current)
            log.write(row.model_dump_json() + "\n")
            log.flush()
            if on_epoch is not None:
                on_epoch(row)


def read_log(run_dir: str | os.PathLike) -> list[EpochLogRow]:
    """The epoch rows of a run folder's ``log.jsonl`` (a partial last line is skipped)."""
    rows = []
    path = Path(run_dir) / LOG_FILE
    if not path.exists():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(EpochLogRow.model_validate(json.loads(line)))
        except (ValueError, TypeError):
            continue
    return rows
