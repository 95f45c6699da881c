"""The job runner's boundary types: what a job is asked to do, what the store keeps, what it streams.

The parameter models (:class:`TrainJobParams`, :class:`EvalJobParams`, :class:`DaggerJobParams`)
carry what the ``studio train`` / ``eval`` / ``dagger`` options take; :mod:`studio.jobs.specs`
turns one into a :class:`JobSpec` (the command's arguments, its paths checked against the data
folder). Paths are strings as the user gave them: relative to the data folder, or absolute.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from studio.core.clock import utc_now
from studio.core.validation import shown

JobKind = Literal["train", "eval", "dagger", "improve"]
JobState = Literal["queued", "running", "done", "failed", "cancelled", "interrupted"]
JobEventType = Literal["state", "progress", "epoch", "trial", "result", "log"]

#: states a job does not leave (a resume is a new job)
FINISHED_STATES: frozenset[str] = frozenset({"done", "failed", "cancelled", "interrupted"})
#: the states of a train job :meth:`studio.jobs.JobRunner.resume` continues
RESUMABLE_STATES: frozenset[str] = frozenset({"failed", "cancelled", "interrupted"})
#: the ``studio`` verb each kind of job runs
VERBS: dict[str, str] = {"train": "train", "eval": "eval", "dagger": "dagger", "improve": "improve"}


class TrainJobParams(BaseModel):
    """``studio train``: which episodes, which model, from which start, for how long.

    Attributes:
        episodes: Episode ids to train on (None: every live episode not labelled failed);
            the filters below narrow either. Those labelled ``split=validation`` validate.
        validation_episodes: More episode ids to validate on.
        success_only: Only episodes labelled successful.
        tags: Only episodes with all these tags.
        source: Only episodes from this source (``scripted``, ``gizmo``, ...).
        model: ``sknet`` or ``baseline`` (None: the command's default; an ``init_checkpoint``'s
            architecture replaces it).
        init_checkpoint: Start from this checkpoint's weights (a fine-tune), inside the data
            folder or a folder of shipped policies the caller allows.
        epochs: Epochs (None: the command's default).
        seed: Seeds initialisation, shuffling and augmentation.
        learning_rate: Adam's step size (``--set learning_rate=``).
        anchor_weight: Pull toward the start checkpoint's weights in a fine-tune (``--set anchor_weight=``).
        imitate: ``operator``: learn only from operator-driven steps (HG-DAgger on rollouts with takeovers).
        threads: CPU threads (None: :func:`studio.jobs.specs.job_threads`).
    """

    model_config = ConfigDict(extra="forbid")

    episodes: list[str] | None = Field(None, min_length=1, max_length=10_000)
    validation_episodes: list[str] | None = Field(None, min_length=1, max_length=10_000)
    success_only: bool = False
    tags: list[str] = Field(default_factory=list, max_length=32)
    source: str | None = Field(None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    model: Literal["sknet", "baseline"] | None = None
    init_checkpoint: str | None = Field(None, min_length=1, max_length=4096)
    epochs: int | None = Field(None, ge=1, le=100_000)
    seed: int | None = Field(None, ge=0, le=2**31 - 1)
    learning_rate: float | None = Field(None, gt=0.0, le=1.0, allow_inf_nan=False)
    anchor_weight: float | None = Field(None, ge=0.0, le=100.0, allow_inf_nan=False)
    imitate: Literal["all", "operator"] | None = None
    threads: int | None = Field(None, ge=1, le=1024)

    @field_validator("tags")
    @classmethod
    def _tags(cls, tags: list[str]) -> list[str]:
        for tag in tags:
            if not tag or len(tag) > 64 or "," in tag or tag != tag.strip() or any(c in tag for c in "\r\n"):
                raise ValueError(f"a tag is 1-64 characters, no commas or surrounding spaces, got {shown(tag)}")
        return tags


class EvalJobParams(BaseModel):
    """``studio eval --checkpoint``: the success table (paper Table I) of one policy.

    Attributes:
        checkpoint: The policy (``*.pt``), inside the data folder or an allowed folder.
        trials_per_height: Trials per bed height.
        bed_heights_cm: Bed heights in cm (the command checks their range).
        seed: Seeds mannequin placement and demonstrator variation.
        threads: Parallel trial processes (None: :func:`studio.jobs.specs.job_threads`).
    """

    model_config = ConfigDict(extra="forbid")

    checkpoint: str = Field(min_length=1, max_length=4096)
    trials_per_height: int = Field(30, ge=1, le=1000)
    bed_heights_cm: list[float] = Field(default_factory=lambda: [56.0, 59.0, 62.0, 65.0, 68.0, 71.0],
                                        min_length=1, max_length=32)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    threads: int | None = Field(None, ge=1, le=1024)

    @field_validator("bed_heights_cm")
    @classmethod
    def _finite_heights(cls, heights: list[float]) -> list[float]:
        return _finite_list(heights)


class DaggerJobParams(BaseModel):
    """``studio dagger``: policy rollouts relabelled by the scripted demonstrator, into the data folder.

    Attributes:
        checkpoint: The policy that drives, inside the data folder or an allowed folder.
        bed_heights_cm: Bed heights of the scenes (None: the command's training heights).
        rollouts_per_height: Scenes per bed height (None: the command's default).
        beta: Share of the demonstrator in the executed command, 0..1 (None: the default).
        seed: Seeds the scenes.
    """

    model_config = ConfigDict(extra="forbid")

    checkpoint: str = Field(min_length=1, max_length=4096)
    bed_heights_cm: list[float] | None = Field(None, min_length=1, max_length=32)
    rollouts_per_height: int | None = Field(None, ge=1, le=1000)
    beta: float | None = Field(None, ge=0.0, le=1.0, allow_inf_nan=False)
    seed: int | None = Field(None, ge=0, le=2**31 - 1)

    @field_validator("bed_heights_cm")
    @classmethod
    def _finite_heights(cls, heights: list[float] | None) -> list[float] | None:
        return None if heights is None else _finite_list(heights)


def _finite_list(values: list[float]) -> list[float]:
    for v in values:
        if v != v or v in (float("inf"), float("-inf")):
            raise ValueError(f"bed heights must be finite numbers in cm, got {v}")
    return values


class ImproveJobParams(BaseModel):
    """``studio improve``: rounds of the demonstrator relabelling a policy's own rollouts, each followed
    by an anchored fine-tune (simulation only; the rounds record their own episodes in the run folder).

    Attributes:
        start_checkpoint: The policy to improve, inside the data folder or an allowed folder.
        rounds: Relabelling + fine-tune rounds.
        threads: CPU threads (None: :func:`studio.jobs.specs.job_threads`).
    """

    model_config = ConfigDict(extra="forbid")

    start_checkpoint: str = Field(min_length=1, max_length=4096)
    rounds: int = Field(1, ge=1, le=10)
    threads: int | None = Field(None, ge=1, le=1024)


class JobSpec(BaseModel):
    """One job to run: ``studio ARGS...`` in a child process, its output in ``run_dir``.

    Attributes:
        kind: ``train``, ``eval`` or ``dagger``.
        args: The command's arguments after ``studio``, the verb first.
        run_dir: The run folder (absolute, inside the data folder): ``job.log`` and what the
            command writes there (a training run's checkpoints).
        params: The parameters it was built from (kept on the record, shown by the page).
        threads: The thread cap of each of its processes (``OMP_NUM_THREADS`` and the like); an
            evaluation's parallel trial processes are its ``--workers``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: JobKind
    args: list[str] = Field(min_length=1)
    run_dir: str = Field(min_length=1)
    params: dict[str, Any] = Field(default_factory=dict)
    threads: int = Field(1, ge=1, le=1024)

    @model_validator(mode="after")
    def _verb_first(self) -> JobSpec:
        if self.args[0] != VERBS[self.kind]:
            raise ValueError(f"a {self.kind} job runs `studio {VERBS[self.kind]}`, its args start with "
                             f"{self.args[0]!r}")
        return self


class JobRecord(BaseModel):
    """A job as the store keeps it.

    Attributes:
        id: ``YYYYMMDD-HHMMSS-xxxx`` (UTC, 4 random hex digits).
        state: ``queued`` → ``running`` → ``done`` | ``failed`` | ``cancelled`` | ``interrupted``
            (the studio stopped while it ran); a queued job can be cancelled too.
        created, started, ended: UTC times (None until they happen).
        exit_code: The child's exit status; negative: ended by that signal (cancel, shutdown).
        last_error_line: Why a job that did not finish says so: the command's ``error:`` line,
            else the log's last line, else what ended it.
        pid: The child's process id (its process group's too) while it runs, kept after.
        progress: The latest ``progress`` line of the command (``step``, ``steps``, ``eta_s``, ...).
        result: The command's ``result`` line (its ``--json`` summary), when it printed one.
    """

    id: str
    kind: JobKind
    params: dict[str, Any]
    args: list[str]
    run_dir: str
    threads: int
    state: JobState
    created: datetime
    started: datetime | None = None
    ended: datetime | None = None
    exit_code: int | None = None
    last_error_line: str | None = None
    pid: int | None = None
    progress: dict[str, Any] | None = None
    result: dict[str, Any] | None = None

    @property
    def finished(self) -> bool:
        return self.state in FINISHED_STATES


class JobEvent(BaseModel):
    """What the runner reports as a job goes (for a WebSocket of job events).

    ``state``: the job's record changed state (payload: the record). ``progress``, ``epoch``,
    ``trial``, ``result``: one ``--progress-jsonl`` line of the command (payload: the line, its
    ``type`` removed). ``log``: any other line of its output (payload: ``{"line": text}``).
    """

    job_id: str
    type: JobEventType
    payload: dict[str, Any]
    time: datetime = Field(default_factory=utc_now)
