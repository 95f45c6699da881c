"""Jobs: training, evaluation and DAgger rollouts as child processes of the studio, kept in the
library's SQLite file, one running at a time, with progress events, cancel and resume.

``runner = JobRunner(JobStore(data_dir), data_dir, on_event=...).start()``;
``runner.submit(train_spec(TrainJobParams(epochs=2), data_dir))``. A job runs the `studio` command
line (``--progress-jsonl``), never the policy in this process: nothing here imports torch.
"""

from studio.jobs.exceptions import JobError, JobParamsError, JobStateError, JobStoreError, UnknownJob
from studio.jobs.models import (
    FINISHED_STATES,
    RESUMABLE_STATES,
    DaggerJobParams,
    EvalJobParams,
    JobEvent,
    JobKind,
    JobRecord,
    JobSpec,
    JobState,
    TrainJobParams,
)
from studio.jobs.runner import JobRunner
from studio.jobs.specs import build_spec, dagger_spec, eval_spec, job_threads, resume_spec, train_spec
from studio.jobs.store import JobStore

__all__ = ["FINISHED_STATES", "RESUMABLE_STATES", "DaggerJobParams", "EvalJobParams", "JobError", "JobEvent",
           "JobKind", "JobParamsError", "JobRecord", "JobRunner", "JobSpec", "JobState", "JobStateError",
           "JobStore", "JobStoreError", "TrainJobParams", "UnknownJob", "build_spec", "dagger_spec", "eval_spec",
           "job_threads", "resume_spec", "train_spec"]
