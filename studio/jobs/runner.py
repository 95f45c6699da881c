"""The job runner: each job one child process running the `studio` command line, so a crash in
training never takes the server down.

A background thread starts queued jobs first in, first out, ``max_running`` at a time (1 by
default), and follows each child's output in ``RUN_DIR/job.log``. A child runs in a process group
of its own (``start_new_session``), ``nice`` 10 (and its session's autogroup, where Linux has them),
with ``OMP_NUM_THREADS`` and the like capped to its job's threads, so on a 2-core machine the live
robot keeps its deadlines.

States: ``queued`` → ``running`` → ``done`` (exit 0) | ``failed`` (its last error line kept) |
``cancelled`` (:meth:`JobRunner.cancel`: the whole group ended, SIGTERM then SIGKILL after a grace
period; the run folder kept) | ``interrupted`` (the studio stopped while it ran: :meth:`shutdown`
ends the children and says so; after a crash :meth:`recover`, called by :meth:`start`, does).
Queued jobs stay queued across a restart and run once the runner starts again.

:meth:`JobRunner.resume` continues a failed, cancelled or interrupted train job as a *new* job
(``studio train --resume --out RUN_DIR``, the same run folder, its ``params`` naming the job it
resumes): the old record keeps its history.
"""

from __future__ import annotations

import logging
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from studio.core.clock import utc_now
from studio.jobs.exceptions import JobParamsError, JobStateError
from studio.jobs.models import JobEvent, JobRecord, JobSpec
from studio.jobs.output import (
    LineReader,
    cut,
    describe_exit,
    is_error_line,
    protocol_line,
    tail_lines,
)
from studio.jobs.specs import LOG_FILE, inside, resume_spec
from studio.jobs.store import JobStore

log = logging.getLogger(__name__)

#: the environment variable that names a child's job (how :meth:`JobRunner.recover` knows its orphans)
JOB_ID_ENV = "STUDIO_JOB_ID"
#: the thread-count variables a child's libraries read (torch's intra-op pool follows OMP)
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS")
#: how much lower a child's CPU priority is than the studio's
NICE_INCREMENT = 10
INTERRUPTED_LINE = "the studio stopped while this job ran"
_PROGRESS_WRITE_S = 1.0  # the latest progress reaches the store at most this often (events: every line)
_IDLE_WAIT_S = 5.0  # with no child to follow the thread sleeps until woken, looking again this often


def _lower_priority() -> None:  # runs in the child between fork and exec, after its setsid
    os.nice(NICE_INCREMENT)
    # Linux with autogroup scheduling (sched(7)) shares the CPU out per session first: the new
    # session's own group would get as much as the whole studio, whatever its nice; lower the group too
    try:
        with open("/proc/self/autogroup", "w") as group:
            group.write(str(NICE_INCREMENT))
    except OSError:
        pass  # no autogroups here (not Linux, or a kernel without them): nice alone applies


@dataclass
class _Running:
    """A child the runner follows."""

    job_id: str
    kind: str
    proc: subprocess.Popen
    reader: LineReader
    error_line: str | None = None
    last_line: str | None = None
    progress: dict[str, Any] | None = None
    progress_written_at: float = 0.0
    result: dict[str, Any] | None = None
    term_sent_at: float | None = None
    killed: bool = False
    cancelled: bool = False
    stopping: bool = False  # ended by shutdown(): interrupted, not cancelled


class JobRunner:
    """Runs jobs from a :class:`JobStore` as child processes.

    Args:
        store: Where jobs are kept.
        data_dir: The data folder; every job's run folder lies inside it.
        max_running: How many jobs run at once.
        command_prefix: What runs a job: ``command_prefix + spec.args``
            (default ``[python, -m, studio]``; tests put a stand-in script here).
        on_event: Called with each :class:`JobEvent` (state changes, progress lines, log lines),
            from the runner's thread and from the threads that call :meth:`submit` / :meth:`cancel`;
            it should return quickly (hand the event to an event loop); what it raises is logged.
        grace_s: How long a cancelled or stopped job has between SIGTERM and SIGKILL.
        poll_s: How often the runner looks at its children and their output.
    """

    def __init__(self, store: JobStore, data_dir: str | os.PathLike, max_running: int = 1,
                 command_prefix: Sequence[str] | None = None, on_event: Callable[[JobEvent], None] | None = None,
                 grace_s: float = 5.0, poll_s: float = 0.1) -> None:
        if max_running < 1:
            raise ValueError(f"max_running must be at least 1, got {max_running}")
        self.store = store
        self.data_dir = Path(data_dir).resolve()
        self.max_running = max_running
        self.command_prefix = list(command_prefix) if command_prefix is not None else [sys.executable, "-m", "studio"]
        self.on_event = on_event
        self.grace_s = grace_s
        self.poll_s = poll_s
        self._cond = threading.Condition(threading.RLock())
        self._running: dict[str, _Running] = {}
        self._stopping = False
        self._queue_changed = True  # look for queued jobs (at start, on submit, when a job ends)
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ lifecycle
    def start(self) -> JobRunner:
        """:meth:`recover`, then start the background thread (queued jobs begin to run)."""
        if self._thread is not None:
            raise JobStateError("the job runner is started already")
        self.recover()
        self._stopping = False
        self._queue_changed = True  # jobs a previous studio left queued
        self._thread = threading.Thread(target=self._loop, name="studio-jobs", daemon=True)
        self._thread.start()
        return self

    def shutdown(self, timeout_s: float | None = None) -> None:
        """Stop the runner: running children are ended (their whole groups, SIGTERM then SIGKILL
        after ``grace_s``) and marked ``interrupted`` (resumable); queued jobs stay queued.
        Waits up to ``timeout_s`` (None: grace period and a little) for the thread to end."""
        with self._cond:
            self._stopping = True
            for job in self._running.values():
                job.stopping = True
                self._terminate(job)
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(self.grace_s + 5.0 if timeout_s is None else timeout_s)
            if not self._thread.is_alive():
                self._thread = None

    def __enter__(self) -> JobRunner:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.shutdown()

    def recover(self) -> list[JobRecord]:
        """Mark the jobs a stopped studio left ``running`` as ``interrupted``; a child of theirs
        still alive (the studio was killed, its child was not) is ended first, so a resume never
        trains beside it. Returns the jobs it marked."""
        marked = []
        for record in self.store.list(states=["running"]):
            with self._cond:
                if record.id in self._running:
                    continue
            if record.pid is not None:
                self._end_orphan(record)
            hint = " (resume it to continue)" if record.kind == "train" else " (start it again)"
            updated = self.store.update(record.id, only_if=["running"], state="interrupted", ended=utc_now(),
                                        last_error_line=INTERRUPTED_LINE + hint)
            if updated is not None:
                marked.append(updated)
                self._emit_state(updated)
        return marked

    # ------------------------------------------------------------------ API
    def submit(self, spec: JobSpec) -> JobRecord:
        """Queue ``spec`` (it runs when the jobs before it have ended). A runner that is not
        started keeps it queued.

        Raises:
            JobParamsError: Its run folder is outside the data folder.
            JobStateError: Another queued or running job writes to the same run folder.
        """
        run_dir = inside(spec.run_dir, self.data_dir, "run_dir")
        if run_dir == self.data_dir:
            raise JobParamsError("run_dir", "a job's run folder is a folder inside the data folder, not the "
                                            "data folder itself")
        spec = spec.model_copy(update={"run_dir": str(run_dir)})
        with self._cond:
            for other in self.store.list(states=["queued", "running"]):
                if Path(other.run_dir) == run_dir:
                    raise JobStateError(f"job {other.id} is {other.state} in {spec.run_dir} already")
            record = self.store.add(spec)
            self._queue_changed = True
            self._emit_state(record)  # under the lock: before the thread can say it runs
            self._cond.notify_all()
        return record

    def cancel(self, job_id: str) -> JobRecord:
        """Cancel a job: a queued one at once; a running one has its process group ended (SIGTERM,
        then SIGKILL after ``grace_s``) and is ``cancelled`` when it is gone (a ``state`` event
        says so; :meth:`wait` waits for it). Returns the record as it is now.

        Raises:
            UnknownJob: No such job.
            JobStateError: It has ended already.
        """
        with self._cond:
            job = self._running.get(job_id)
            if job is not None:
                job.cancelled = True
                self._terminate(job)
                self._cond.notify_all()
                return self.store.get(job_id)
            record = self.store.update(job_id, only_if=["queued"], state="cancelled", ended=utc_now())
        if record is not None:
            self._emit_state(record)
            return record
        record = self.store.get(job_id)
        raise JobStateError(f"job {job_id} is {record.state}; only a queued or running job can be cancelled")

    def resume(self, job_id: str, epochs: int | None = None) -> JobRecord:
        """Queue a new job that continues train job ``job_id`` from its run folder's ``last.pt``
        (``studio train --resume``; ``epochs``: a new total, else the run's own).

        Raises:
            UnknownJob: No such job.
            JobStateError: Not a failed, cancelled or interrupted train job, or its run is queued
                or running again already.
            JobParamsError: Its run folder has nothing to resume from.
        """
        return self.submit(resume_spec(self.store.get(job_id), epochs))

    def get(self, job_id: str) -> JobRecord:
        """The job ``job_id`` (UnknownJob if none)."""
        return self.store.get(job_id)

    def log_tail(self, job_id: str, lines: int = 50) -> list[str]:
        """The last ``lines`` lines of the job's log (its run folder's ``job.log``, which a resumed
        run's jobs share), without the ``--progress-jsonl`` lines: those are events.

        Raises:
            UnknownJob: No such job.
        """
        record = self.store.get(job_id)
        return tail_lines(Path(record.run_dir) / LOG_FILE, lines)

    def wait(self, job_id: str, timeout_s: float) -> JobRecord:
        """The job once it has ended, or as it is after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            record = self.store.get(job_id)
            if record.finished or time.monotonic() >= deadline:
                return record
            time.sleep(min(0.05, self.poll_s))

    # ------------------------------------------------------------ the thread
    def _loop(self) -> None:
        while True:
            with self._cond:
                jobs = list(self._running.values())
            for job in jobs:
                try:
                    self._follow(job)
                except Exception:  # noqa: BLE001  (the runner must outlive a bad job)
                    log.exception("job %s: following it failed", job.job_id)
            with self._cond:
                if self._stopping and not self._running:
                    return
                started = []
                if self._queue_changed and not self._stopping and len(self._running) < self.max_running:
                    self._queue_changed = False
                    started = self._start_queued()
            for record in started:
                self._emit_state(record)
            with self._cond:
                if not self._queue_changed and not (self._stopping and not self._running):
                    # children to follow: every poll_s; none: until a submit wakes the thread
                    self._cond.wait(self.poll_s if self._running else _IDLE_WAIT_S)

    def _start_queued(self) -> list[JobRecord]:
        """Start queued jobs while fewer than ``max_running`` run (the caller holds the lock)."""
        started = []
        while len(self._running) < self.max_running:
            record = self.store.next_queued()
            if record is None:
                break
            started.append(self._start(record))
        return started

    def _start(self, record: JobRecord) -> JobRecord:
        run_dir = Path(record.run_dir)
        command = [*self.command_prefix, *record.args]
        now = utc_now()
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            with open(run_dir / LOG_FILE, "ab") as out:
                out.write(f"--- job {record.id} started {now.isoformat(timespec='seconds')}: "
                          f"{shlex.join(['studio', *record.args])}\n".encode())
                out.flush()  # before the child appends to the same file
                offset = out.tell()
                proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                        env=self._child_env(record), start_new_session=True,
                                        preexec_fn=_lower_priority, close_fds=True)
        except OSError as exc:
            return self.store.update(record.id, state="failed", started=now, ended=utc_now(),
                                     last_error_line=cut(f"cannot start {shlex.join(command[:3])}: "
                                                         f"{exc.strerror or exc}"))
        self._running[record.id] = _Running(job_id=record.id, kind=record.kind, proc=proc,
                                            reader=LineReader(run_dir / LOG_FILE, offset))
        return self.store.update(record.id, state="running", started=now, pid=proc.pid)

    def _child_env(self, record: JobRecord) -> dict[str, str]:
        env = dict(os.environ)
        env.update({name: str(record.threads) for name in THREAD_ENV})
        env[JOB_ID_ENV] = record.id
        env["PYTHONUNBUFFERED"] = "1"  # lines reach the log as they are printed
        return env

    def _follow(self, job: _Running) -> None:
        """Read the child's new output; finish the job if it has exited; SIGKILL it if it outlives
        its grace period."""
        code = job.proc.poll()
        self._read(job, final=code is not None)
        if code is not None:
            self._finish(job, code)
        elif job.term_sent_at is not None and not job.killed and time.monotonic() - job.term_sent_at > self.grace_s:
            job.killed = True
            _signal_group(job.proc.pid, signal.SIGKILL)

    def _read(self, job: _Running, final: bool) -> None:
        for line in job.reader.lines(final=final):
            message = protocol_line(line)
            if message is not None:
                kind = message.pop("type")
                if kind == "progress":
                    job.progress = message
                    now = time.monotonic()
                    if now - job.progress_written_at >= _PROGRESS_WRITE_S:
                        job.progress_written_at = now
                        self.store.update(job.job_id, progress=message)
                elif kind == "result":
                    job.result = message
                    self.store.update(job.job_id, result=message)
                self._emit(JobEvent(job_id=job.job_id, type=kind, payload=message))
                continue
            if line.strip():
                job.last_line = cut(line.strip())
                if is_error_line(line):
                    job.error_line = job.last_line
            self._emit(JobEvent(job_id=job.job_id, type="log", payload={"line": cut(line)}))

    def _finish(self, job: _Running, code: int) -> None:
        _signal_group(job.proc.pid, signal.SIGKILL)  # what it left behind in its group
        job.reader.close()
        error = None
        if job.stopping and code != 0:
            state = "interrupted"
            error = INTERRUPTED_LINE + (" (resume it to continue)" if job.kind == "train" else " (start it again)")
        elif job.cancelled and code != 0:
            state = "cancelled"
        elif code == 0:
            state = "done"
        else:
            state = "failed"
            error = job.error_line or (describe_exit(code) if code < 0 else job.last_line) or describe_exit(code)
        # the log is complete before the job is seen ended: a reader that sees it finished reads the footer too
        try:
            with open(Path(self.store.get(job.job_id).run_dir) / LOG_FILE, "ab") as out:
                out.write(f"--- job {job.job_id} {state} ({describe_exit(code)})\n".encode())
        except OSError:
            pass
        record = self.store.update(job.job_id, state=state, ended=utc_now(), exit_code=code, last_error_line=error,
                                   progress=job.progress, result=job.result)
        with self._cond:
            self._running.pop(job.job_id, None)
            self._queue_changed = True
            self._cond.notify_all()
        self._emit_state(record)

    # --------------------------------------------------------------- helpers
    def _terminate(self, job: _Running) -> None:
        if job.term_sent_at is None:
            job.term_sent_at = time.monotonic()
            _signal_group(job.proc.pid, signal.SIGTERM)

    def _end_orphan(self, record: JobRecord) -> None:
        """End the process group of ``record``'s child if that process is still alive and is the
        job's (its environment names the job: a reused pid is left alone). Linux only (/proc)."""
        try:
            environ = Path(f"/proc/{record.pid}/environ").read_bytes()
        except OSError:
            return
        if f"{JOB_ID_ENV}={record.id}".encode() not in environ.split(b"\0"):
            return
        _signal_group(record.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        while _group_alive(record.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        _signal_group(record.pid, signal.SIGKILL)

    def _emit_state(self, record: JobRecord) -> None:
        self._emit(JobEvent(job_id=record.id, type="state", payload=record.model_dump(mode="json")))

    def _emit(self, event: JobEvent) -> None:
        if self.on_event is None:
            return
        try:
            self.on_event(event)
        except Exception:  # noqa: BLE001  (a listener's bug must not stop the jobs)
            log.exception("job %s: the event listener failed", event.job_id)


def _signal_group(pgid: int, signum: int) -> None:
    try:
        os.killpg(pgid, signum)
    except (ProcessLookupError, PermissionError):
        pass


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
