"""The Jobs view's API bodies: the train form and its plan, an evaluation, the policies list.

The runner's own models travel as they are (:class:`~studio.jobs.models.JobRecord`,
:class:`~studio.jobs.models.JobEvent`): one definition from the store to the wire.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from studio.episodes.query import EpisodeQuery
from studio.jobs.models import JobRecord

Recipe = Literal["finetune", "scratch", "improve", "interventions"]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class TrainForm(_Request):
    """Train a policy on the episodes a filter selects.

    Recipes: ``finetune`` the start policy on them (the default: the shipped policy, a few
    anchored epochs at a small step), ``scratch`` (the paper's recipe: a new network, the full
    epoch budget), ``improve`` (rounds of the demonstrator relabelling the start policy's own
    rollouts, then an anchored fine-tune: ``studio improve``; simulation only, it records its own
    episodes), ``interventions`` (HG-DAgger: fine-tune the start policy on the operator-driven steps of
    its rollouts with takeovers — the filter's episodes of source ``policy`` tagged ``takeover``, failed
    ones included; the policy's own steps are not imitated). Episodes labelled ``split=validation`` validate; with none, ``hold_out`` keeps one
    of every nine aside (at least one, when there are three or more).
    """

    query: EpisodeQuery = Field(default_factory=EpisodeQuery, description="the Episodes view's filter")
    recipe: Recipe = "finetune"
    model: Literal["sknet", "baseline"] = "sknet"
    start_policy: str | None = Field(default=None, max_length=4096,
                                     description="a policy path (the policies list's `path`); default: the shipped one")
    epochs: int | None = Field(default=None, ge=1, le=100_000)
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1)
    learning_rate: float | None = Field(default=None, gt=0.0, le=1.0)
    rounds: int = Field(default=1, ge=1, le=10, description="improve: relabelling rounds")
    hold_out: bool = True


class TrainPlan(BaseModel):
    """What a train form would run, before anything starts (the form's live count and estimate)."""

    episodes: int = Field(description="episodes the filter selects (test-split ones left out)")
    train_episodes: int
    validation_episodes: int
    validation: Literal["labelled", "held_out", "none"]
    epochs: int
    estimate_s: float | None
    estimate_basis: str
    notes: list[str]
    refusal: str | None = Field(None, description="why this form cannot run, in one line (nothing starts)")


class TrainStarted(BaseModel):
    job: JobRecord
    plan: TrainPlan


class EvalForm(_Request):
    """Evaluate a policy (paper Table I): ``trials`` per bed height, known 59 / 65 / 71, unknown 56 / 62 / 68."""

    policy: str = Field(min_length=1, max_length=4096, description="a policy path (the policies list's `path`)")
    trials: int = Field(default=30, ge=1, le=1000)
    bed_heights_cm: list[float] = Field(default_factory=lambda: [56.0, 59.0, 62.0, 65.0, 68.0, 71.0],
                                        min_length=1, max_length=32)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class ResumeRequest(_Request):
    epochs: int | None = Field(default=None, ge=1, le=100_000)


class PolicyInfo(BaseModel):
    """One policy: a shipped checkpoint, or the best checkpoint a training job produced."""

    path: str
    name: str
    origin: Literal["shipped", "job"]
    job_id: str | None = None
    model: str | None = None
    episodes: int | None = Field(None, description="episodes it was trained on (train + validation)")
    data_hash: str | None = None
    recipe: str | None = None
    epochs: int | None = None
    best_validation_loss: float | None = None
    validation_source: str | None = Field(None, description="`validation` (held-out episodes) or `train`")
    drive: dict[str, Any] | None = None
    last_evaluation: dict[str, Any] | None = Field(None, description="the latest evaluation job's result")
    last_evaluation_job: str | None = None
    error: str | None = Field(None, description="why its details could not be read")


class PolicyList(BaseModel):
    policies: list[PolicyInfo]


class PolicyRename(_Request):
    path: str = Field(min_length=1, max_length=4096)
    name: str = Field(min_length=1, max_length=80, pattern=r"^[^\x00-\x1f]+$")


class PolicyRef(_Request):
    path: str = Field(min_length=1, max_length=4096)


class JobList(BaseModel):
    jobs: list[JobRecord]


class JobLog(BaseModel):
    job_id: str
    lines: list[str]


class JobCurves(BaseModel):
    """The run's ``log.jsonl`` rows (one per epoch: losses per term, timing), oldest first."""

    job_id: str
    rows: list[dict[str, Any]]
