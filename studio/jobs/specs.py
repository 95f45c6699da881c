"""Parameters → the command a job runs, with every path kept inside the data folder.

A job's command is ``studio VERB --data=DATA ... --progress-jsonl``: options are written
``--option=value`` so no value can pass for an option. Files a job reads (a start checkpoint,
the policy to evaluate) must lie inside the data folder or one of the ``read_dirs`` the caller
allows (the shipped policies' folder, say); what a job writes goes to its run folder,
``DATA/runs/KIND-ID``, always inside the data folder. ``..`` is refused outright.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable
from pathlib import Path

from studio.core.clock import utc_now
from studio.episodes.exceptions import InvalidEpisodeRef
from studio.episodes.ids import validate_episode_id
from studio.jobs.exceptions import JobError, JobParamsError, JobStateError
from studio.jobs.models import (RESUMABLE_STATES, DaggerJobParams, EvalJobParams, ImproveJobParams, JobRecord, JobSpec,
                                TrainJobParams)

#: the data folder's subfolder of run folders
RUNS_DIR = "runs"
#: an evaluation's plots (`studio eval --plots`), in its run folder
PLOTS_DIR = "plots"
#: the environment variable that caps a job's threads (:func:`job_threads`)
THREADS_ENV = "STUDIO_JOB_THREADS"
#: the file of a job's output in its run folder
LOG_FILE = "job.log"
#: an evaluation job's trials (``studio eval --trials-out``) in its run folder
TRIALS_FILE = "trials.jsonl"
#: what a training run folder holds (policy.config's names; a job does not import the policy)
RESUME_CHECKPOINT = "last.pt"
RUN_CONFIG = "config.json"

PathLike = str | os.PathLike


def job_threads(cpu_count: int | None = None) -> int:
    """A job's thread cap: ``$STUDIO_JOB_THREADS``, else all cores but one (1 on a 2-core machine),
    so the live robot keeps a core of its own.

    Raises:
        JobError: ``STUDIO_JOB_THREADS`` is not a whole number of at least 1.
    """
    text = os.environ.get(THREADS_ENV, "").strip()
    if text:
        try:
            threads = int(text)
        except ValueError:
            threads = 0
        if threads < 1:
            raise JobError(f"{THREADS_ENV} must be a whole number of threads, at least 1, got {text!r}")
        return threads
    return max(1, (cpu_count or os.cpu_count() or 1) - 1)


def new_run_dir(data_dir: PathLike, kind: str) -> Path:
    """A fresh run folder path ``DATA/runs/KIND-YYYYMMDD-HHMMSS-xxxx`` (not created)."""
    return Path(data_dir).resolve() / RUNS_DIR / f"{kind}-{utc_now():%Y%m%d-%H%M%S}-{secrets.token_hex(2)}"


def inside(path: PathLike, data_dir: PathLike, field: str, read_dirs: Iterable[PathLike] = ()) -> Path:
    """``path`` (relative to the data folder, or absolute) resolved, if it stays inside the data
    folder or one of ``read_dirs``.

    Raises:
        JobParamsError: ``..`` in it, or it resolves (links followed) elsewhere.
    """
    text = os.fspath(path)
    if not text or "\0" in text:
        raise JobParamsError(field, f"{text!r} is not a path")
    if ".." in Path(text).parts:
        raise JobParamsError(field, f"{text!r}: '..' is not allowed in a job's paths")
    data = Path(data_dir).resolve()
    resolved = (data / text).resolve()  # an absolute ``text`` replaces ``data``
    roots = [data, *(Path(d).resolve() for d in read_dirs)]
    if not any(resolved.is_relative_to(root) for root in roots):
        raise JobParamsError(field, f"{text!r} is outside the data folder {data}")
    return resolved


def readable_file(path: PathLike, data_dir: PathLike, field: str, read_dirs: Iterable[PathLike] = ()) -> Path:
    """:func:`inside`, and a file that can be read."""
    resolved = inside(path, data_dir, field, read_dirs)
    if not resolved.is_file():
        raise JobParamsError(field, f"no file at {os.fspath(path)!r}")
    if not os.access(resolved, os.R_OK):
        raise JobParamsError(field, f"{os.fspath(path)!r} cannot be read")
    return resolved


def _episode_ids(ids: list[str] | None, field: str) -> str | None:
    if ids is None:
        return None
    for episode_id in ids:
        try:
            validate_episode_id(episode_id)
        except InvalidEpisodeRef as exc:
            raise JobParamsError(field, str(exc)) from None
    return ",".join(ids)


def _heights(heights: list[float]) -> str:
    return ",".join(f"{h:g}" for h in heights)


def train_spec(params: TrainJobParams, data_dir: PathLike, read_dirs: Iterable[PathLike] = ()) -> JobSpec:
    """The ``studio train`` job ``params`` ask for, into a new run folder.

    Raises:
        JobParamsError: A path leaves the allowed folders, the start checkpoint is not a readable
            file, or an episode id is not one.
    """
    data = Path(data_dir).resolve()
    run_dir = new_run_dir(data, "train")
    threads = params.threads or job_threads()
    args = ["train", f"--data={data}", f"--out={run_dir}", f"--threads={threads}", "--progress-jsonl"]
    episodes = _episode_ids(params.episodes, "episodes")
    if episodes is not None:
        args.append(f"--episodes={episodes}")
    validation = _episode_ids(params.validation_episodes, "validation_episodes")
    if validation is not None:
        args.append(f"--validation-episodes={validation}")
    if params.success_only:
        args.append("--success-only")
    args += [f"--tag={tag}" for tag in params.tags]
    if params.source is not None:
        args.append(f"--source={params.source}")
    if params.model is not None:
        args.append(f"--model={params.model}")
    if params.init_checkpoint is not None:
        args.append(f"--init={readable_file(params.init_checkpoint, data, 'init_checkpoint', read_dirs)}")
    if params.epochs is not None:
        args.append(f"--epochs={params.epochs}")
    if params.seed is not None:
        args.append(f"--seed={params.seed}")
    if params.learning_rate is not None:
        args += ["--set", f"learning_rate={params.learning_rate!r}"]
    if params.anchor_weight is not None:
        args += ["--set", f"anchor_weight={params.anchor_weight!r}"]
    if params.imitate is not None:
        args.append(f"--imitate={params.imitate}")
    return JobSpec(kind="train", args=args, run_dir=str(run_dir), params=params.model_dump(mode="json"),
                   threads=threads)


def eval_spec(params: EvalJobParams, data_dir: PathLike, read_dirs: Iterable[PathLike] = ()) -> JobSpec:
    """The ``studio eval --checkpoint`` job ``params`` ask for: ``threads`` trial processes
    (``--workers``) of one thread each; its trials go to the run folder.

    Raises:
        JobParamsError: The checkpoint is outside the allowed folders or not a readable file.
    """
    data = Path(data_dir).resolve()
    run_dir = new_run_dir(data, "eval")
    threads = params.threads or job_threads()
    checkpoint = readable_file(params.checkpoint, data, "checkpoint", read_dirs)
    args = ["eval", f"--checkpoint={checkpoint}", f"--trials={params.trials_per_height}",
            f"--bed-heights={_heights(params.bed_heights_cm)}", f"--seed={params.seed}", f"--workers={threads}",
            f"--trials-out={run_dir / TRIALS_FILE}", f"--plots={run_dir / PLOTS_DIR}", "--progress-jsonl"]
    # ``threads`` trial processes of one thread each (a policy steps on one thread)
    return JobSpec(kind="eval", args=args, run_dir=str(run_dir), params=params.model_dump(mode="json"), threads=1)


def dagger_spec(params: DaggerJobParams, data_dir: PathLike, read_dirs: Iterable[PathLike] = ()) -> JobSpec:
    """The ``studio dagger`` job ``params`` ask for: its episodes go into the data folder, its log
    to a run folder. It steps one world on one thread.

    Raises:
        JobParamsError: The checkpoint is outside the allowed folders or not a readable file.
    """
    data = Path(data_dir).resolve()
    run_dir = new_run_dir(data, "dagger")
    checkpoint = readable_file(params.checkpoint, data, "checkpoint", read_dirs)
    args = ["dagger", f"--checkpoint={checkpoint}", f"--data={data}", "--progress-jsonl"]
    if params.bed_heights_cm is not None:
        args.append(f"--bed-heights={_heights(params.bed_heights_cm)}")
    if params.rollouts_per_height is not None:
        args.append(f"--rollouts={params.rollouts_per_height}")
    if params.beta is not None:
        args.append(f"--beta={params.beta!r}")
    if params.seed is not None:
        args.append(f"--seed={params.seed}")
    return JobSpec(kind="dagger", args=args, run_dir=str(run_dir), params=params.model_dump(mode="json"),
                   threads=1)


def improve_spec(params: ImproveJobParams, data_dir: PathLike, read_dirs: Iterable[PathLike] = ()) -> JobSpec:
    """The ``studio improve`` job ``params`` ask for: its rounds (rollouts, relabelled data, fine-tunes)
    go into the run folder; rerunning the same job resumes it.

    Raises:
        JobParamsError: The start checkpoint is outside the allowed folders or not a readable file.
    """
    data = Path(data_dir).resolve()
    run_dir = new_run_dir(data, "improve")
    threads = params.threads or job_threads()
    start = readable_file(params.start_checkpoint, data, "start_checkpoint", read_dirs)
    args = ["improve", f"--start={start}", f"--rounds={params.rounds}", f"--out={run_dir}", f"--threads={threads}"]
    return JobSpec(kind="improve", args=args, run_dir=str(run_dir), params=params.model_dump(mode="json"),
                   threads=threads)


def build_spec(params: TrainJobParams | EvalJobParams | DaggerJobParams, data_dir: PathLike,
               read_dirs: Iterable[PathLike] = ()) -> JobSpec:
    """The job of any kind of parameters (:func:`train_spec`, :func:`eval_spec`, :func:`dagger_spec`)."""
    if isinstance(params, TrainJobParams):
        return train_spec(params, data_dir, read_dirs)
    if isinstance(params, EvalJobParams):
        return eval_spec(params, data_dir, read_dirs)
    if isinstance(params, DaggerJobParams):
        return dagger_spec(params, data_dir, read_dirs)
    raise TypeError(f"no job is made of {type(params).__name__}")


def resume_spec(record: JobRecord, epochs: int | None = None) -> JobSpec:
    """``studio train --resume --out RUN_DIR``: the train job ``record`` continued in its own run
    folder from its ``last.pt``, with the settings it started with (``epochs``: a new total).

    Raises:
        JobStateError: Not a train job, or not failed / cancelled / interrupted.
        JobParamsError: Its run folder has no ``last.pt`` to continue from.
    """
    if record.kind != "train":
        raise JobStateError(f"job {record.id} is a {record.kind} job; only a train job can be resumed")
    if record.state not in RESUMABLE_STATES:
        raise JobStateError(f"job {record.id} is {record.state}; only a failed, cancelled or interrupted "
                            "train job can be resumed")
    if not (Path(record.run_dir) / RESUME_CHECKPOINT).is_file():
        raise JobParamsError("run_dir", f"job {record.id} has no last.pt in {record.run_dir} to resume from "
                                        "(it ended before its first epoch did): start it again")
    if epochs is None:  # `studio train --resume` without --epochs would go on to the default total
        epochs = _run_epochs(Path(record.run_dir))
    if epochs is not None and epochs < 1:
        raise JobParamsError("epochs", f"must be at least 1, got {epochs}")
    args = ["train", "--resume", f"--out={record.run_dir}", "--progress-jsonl"]
    if epochs is not None:
        args.append(f"--epochs={epochs}")
    return JobSpec(kind="train", args=args, run_dir=record.run_dir,
                   params={"resume_of": record.id, "epochs": epochs}, threads=record.threads)


def _run_epochs(run_dir: Path) -> int | None:
    """The epoch total a training run was started with (its ``config.json``), None if unreadable."""
    try:
        epochs = json.loads((run_dir / RUN_CONFIG).read_text(encoding="utf-8")).get("epochs")
    except (OSError, ValueError, AttributeError):
        return None
    return epochs if isinstance(epochs, int) and epochs >= 1 else None
