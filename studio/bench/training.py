"""A training job beside a benchmark, and the same job alone.

``studio bench teleop --during-training`` records :data:`TRAINING_EPISODES` scripted demonstrations
into its data folder (:func:`record_training_set`), starts a training job from scratch in the
served studio as the page's Train form does (:class:`ServedTrainingJob`: ``POST /api/jobs/train``,
so the studio's own job runner starts the child: its own session, ``nice`` +10, the default thread
cap), and compares the epochs that overlapped the measurement (:func:`overlapping`) with the same
epochs of the same job run alone, without the server (:class:`TrainingJob`: a job runner of the
bench's own, the same command). Epochs are read from the run folder's ``log.jsonl`` in both.
"""

from __future__ import annotations

import json
import statistics
import time
import urllib.error
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from studio.bench.serving import Api
from studio.jobs import FINISHED_STATES, JobRecord, JobRunner, JobStore, TrainJobParams, train_spec

#: scripted demonstrations the job trains on (an epoch of two takes a few seconds on one core)
TRAINING_EPISODES = 2
#: epochs the job is asked for: more than any measurement lasts (the bench cancels it)
JOB_EPOCHS = 400
_POLL_S = 0.2  # how often the bench looks at the run folder's log.jsonl while it waits


def training_form(seed: int = 0) -> dict[str, Any]:
    """The Train form the bench submits: from scratch, the default model, the default thread cap."""
    return {"recipe": "scratch", "epochs": JOB_EPOCHS, "seed": seed}


def record_training_set(data_dir: Path, episodes: int = TRAINING_EPISODES, seed: int = 0) -> list[str]:
    """Record ``episodes`` scripted demonstrations into ``data_dir``; returns their ids."""
    from studio.episodes import EpisodeLibrary
    from studio.workflows.demo import record_scripted_episodes

    with EpisodeLibrary(data_dir) as library:
        return [e.id for e in record_scripted_episodes(library, episodes, seed=seed)]


@dataclass(frozen=True)
class Epoch:
    """One finished epoch of a job (a ``log.jsonl`` row).

    Attributes:
        number: Epochs completed (1-based).
        epoch_s: Its wall time (training, and validation when it validated).
        ended_s: When it ended (seconds since the Unix epoch).
    """

    number: int
    epoch_s: float
    ended_s: float

    @property
    def started_s(self) -> float:
        return self.ended_s - self.epoch_s


def read_epochs(run_dir: Path) -> list[Epoch]:
    """The epochs in ``run_dir/log.jsonl`` so far (a line being written is skipped)."""
    try:
        lines = (Path(run_dir) / "log.jsonl").read_text(encoding="utf-8").splitlines()
    except OSError:
        return []
    epochs = []
    for line in lines:
        try:
            row = json.loads(line)
            ended = datetime.fromisoformat(row["time"].replace("Z", "+00:00")).timestamp()
            epochs.append(Epoch(number=int(row["epoch"]), epoch_s=float(row["epoch_s"]), ended_s=ended))
        except (ValueError, KeyError, TypeError):
            continue
    return epochs


def _wait_epochs(run_dir: Path, count: int, timeout_s: float, ended: Callable[[], str | None]) -> list[Epoch]:
    """Wait until ``run_dir`` logs ``count`` epochs; ``ended()`` says why the job ended (None: it runs)."""
    deadline = time.monotonic() + timeout_s
    next_check = 0.0
    while True:
        epochs = read_epochs(run_dir)
        if len(epochs) >= count:
            return epochs
        now = time.monotonic()
        if now >= next_check:  # the job's state, once a second
            next_check = now + 1.0
            why = ended()
            if why is not None:
                epochs = read_epochs(run_dir)
                if len(epochs) >= count:
                    return epochs
                raise RuntimeError(f"the training job {why} after {len(epochs)} epochs; its log: "
                                   f"{Path(run_dir) / 'job.log'}")
        if now >= deadline:
            raise RuntimeError(f"the training job finished {len(epochs)} of {count} epochs in {timeout_s:.0f} s; "
                               f"its log: {Path(run_dir) / 'job.log'}")
        time.sleep(_POLL_S)


def _ended_line(record: dict[str, Any]) -> str | None:
    if record["state"] not in FINISHED_STATES:
        return None
    return f"{record['id']} ended {record['state']}: {record.get('last_error_line') or ''}".rstrip(": ")


class ServedTrainingJob:
    """A training job the served studio runs, started as the page's Train form starts one.

    Args:
        http: The served studio's API.
        form: The Train form (:func:`training_form`).
    """

    def __init__(self, http: Api, form: dict[str, Any]) -> None:
        self.http = http
        self.form = form
        self.record: dict[str, Any] | None = None

    def start(self) -> ServedTrainingJob:
        """``POST /api/jobs/train``.

        Raises:
            RuntimeError: The studio refused it (its one line).
        """
        try:
            self.record = self.http.post("/api/jobs/train", self.form)["job"]
        except urllib.error.HTTPError as exc:
            raise RuntimeError(f"the studio refused the training job: {exc.read().decode(errors='replace')}") from None
        return self

    @property
    def run_dir(self) -> Path:
        return Path(self.record["run_dir"])

    def refresh(self) -> dict[str, Any]:
        """The job as the studio has it now."""
        self.record = self.http.get(f"/api/jobs/{self.record['id']}")
        return self.record

    def wait_epochs(self, count: int, timeout_s: float) -> list[Epoch]:
        """Wait until ``count`` epochs have ended; returns them all.

        Raises:
            RuntimeError: The job ended first, or ``timeout_s`` passed.
        """
        return _wait_epochs(self.run_dir, count, timeout_s, lambda: _ended_line(self.refresh()))

    def stop(self, timeout_s: float = 30.0) -> dict[str, Any]:
        """Cancel the job if it still runs and wait for it to end; returns its record."""
        if self.record is None:
            raise RuntimeError("the training job was not started")
        if _ended_line(self.refresh()) is None:
            try:
                self.record = self.http.post(f"/api/jobs/{self.record['id']}/cancel")
            except urllib.error.HTTPError:  # it ended meanwhile
                pass
        deadline = time.monotonic() + timeout_s
        while _ended_line(self.refresh()) is None and time.monotonic() < deadline:
            time.sleep(_POLL_S)
        return self.record

    def params(self) -> TrainJobParams:
        """The job's parameters (what the studio made of the form: the episodes, the epochs, ...)."""
        return TrainJobParams.model_validate({k: v for k, v in self.record["params"].items()
                                              if k in TrainJobParams.model_fields})


class TrainingJob:
    """A train job in ``data_dir`` through a :class:`JobRunner` of its own (no studio serving).

    ``with TrainingJob(data_dir, params) as job: job.wait_epochs(3, 120)``; leaving the block
    cancels it (:meth:`stop`).

    Args:
        data_dir: The data folder (its episodes; the run folder goes in ``runs/``).
        params: The job's parameters.
        poll_s: How often the runner follows the child.
    """

    def __init__(self, data_dir: Path, params: TrainJobParams, poll_s: float = 0.1) -> None:
        self.data_dir = Path(data_dir)
        self.params = params
        self._poll_s = poll_s
        self._store: JobStore | None = None
        self._runner: JobRunner | None = None
        self.job_id: str | None = None

    def start(self) -> TrainingJob:
        """Start the runner and submit the job (it starts at once: nothing else is queued)."""
        self._store = JobStore(self.data_dir)
        self._runner = JobRunner(self._store, self.data_dir, poll_s=self._poll_s).start()
        self.job_id = self._runner.submit(train_spec(self.params, self.data_dir)).id
        return self

    def __enter__(self) -> TrainingJob:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def record(self) -> JobRecord:
        """The job as the store keeps it now."""
        return self._runner.get(self.job_id)

    def wait_epochs(self, count: int, timeout_s: float) -> list[Epoch]:
        """Wait until ``count`` epochs have ended; returns them all.

        Raises:
            RuntimeError: The job ended first, or ``timeout_s`` passed.
        """
        return _wait_epochs(Path(self.record.run_dir), count, timeout_s,
                            lambda: _ended_line(self.record.model_dump(mode="json")))

    def stop(self, timeout_s: float = 30.0) -> JobRecord | None:
        """Cancel the job if it still runs, wait for it to end, stop the runner; returns its record."""
        if self._runner is None:
            return None
        record = None
        try:
            if self.job_id is not None:
                if not self.record.finished:
                    self._runner.cancel(self.job_id)
                record = self._runner.wait(self.job_id, timeout_s)
        finally:
            self._runner.shutdown()
            self._store.close()
            self._runner = None
        return record


def overlapping(epochs: list[Epoch], start_s: float, end_s: float) -> list[Epoch]:
    """The epochs that ran mostly (at least half their time) between ``start_s`` and ``end_s``."""
    def inside_s(epoch: Epoch) -> float:
        return max(0.0, min(epoch.ended_s, end_s) - max(epoch.started_s, start_s))

    return [e for e in epochs if e.epoch_s > 0 and inside_s(e) >= 0.5 * e.epoch_s]


def median_epoch_s(epochs: list[Epoch]) -> float | None:
    """The median epoch time, None for no epochs."""
    return statistics.median(e.epoch_s for e in epochs) if epochs else None
