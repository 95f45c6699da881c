"""The job runner with a stand-in command (a small script in place of `studio`): states in order,
first in first out, failures with their error line, cancel ends the whole process group, a restart
marks the jobs a killed studio left running interrupted, resume runs `train --resume`, progress
lines become events."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from studio.jobs import JobEvent, JobParamsError, JobRunner, JobSpec, JobStateError, JobStore, UnknownJob
from waiting import poll

STANDIN = textwrap.dedent('''
    """Stands in for `studio`: ARGS = VERB [--out=DIR] [--behave=MODE] [--release=FILE] ..."""
    import json, os, signal, subprocess, sys, time

    args = sys.argv[1:]
    opts = dict(a[2:].split("=", 1) for a in args if a.startswith("--") and "=" in a)
    out = opts.get("out", ".")
    os.makedirs(out, exist_ok=True)
    mode = opts.get("behave", "ok")
    with open(os.path.join(out, "argv.json"), "w") as fh:
        json.dump({"argv": args, "nice": os.nice(0), "pid": os.getpid(), "pgid": os.getpgid(0),
                   "sid": os.getsid(0), "omp": os.environ.get("OMP_NUM_THREADS"),
                   "job": os.environ.get("STUDIO_JOB_ID"),
                   "autogroup": open("/proc/self/autogroup").read() if os.path.exists("/proc/self/autogroup")
                   else None}, fh)

    def line(**fields):
        print(json.dumps(fields), flush=True)

    if mode == "ok":
        print("loading 2 episodes", flush=True)
        for step in (1, 2, 3):
            line(type="progress", epoch=1, epochs=1, step=step, steps=3, elapsed_s=step * 0.1, eta_s=0.3 - step * 0.1)
        line(type="epoch", epoch=1, epochs=1, train_loss=0.5, validation_loss=None)
        print('{"not": "a progress line"}', flush=True)
        line(type="result", run_dir=out, epochs=1)
        sys.exit(0)
    if mode == "hold":  # until the test drops the release file
        while not os.path.exists(opts["release"]):
            time.sleep(0.02)
        sys.exit(0)
    if mode == "fail":
        open(os.path.join(out, "last.pt"), "w").close()
        with open(os.path.join(out, "config.json"), "w") as fh:
            json.dump({"epochs": 4}, fh)
        print("Traceback (most recent call last): nothing of the kind", file=sys.stderr, flush=True)
        print("studio train: error: no training episodes match (every live episode)", file=sys.stderr, flush=True)
        print("a line after it", flush=True)
        sys.exit(2)
    if mode in ("sleep", "stubborn"):
        # a grandchild that shrugs off SIGTERM: only ending the whole group ends it
        ready = os.path.join(out, "grandchild-ready")
        child = subprocess.Popen([sys.executable, "-c",
                                  "import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                                  "open(sys.argv[1], 'w').close(); time.sleep(120)", ready])
        while not os.path.exists(ready):
            time.sleep(0.01)
        if mode == "stubborn":
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        with open(os.path.join(out, "pids.tmp"), "w") as fh:
            json.dump([os.getpid(), child.pid], fh)
        os.replace(os.path.join(out, "pids.tmp"), os.path.join(out, "pids.json"))
        time.sleep(120)
    sys.exit(f"unknown mode {mode}")
''')

SERVER = textwrap.dedent('''
    """A studio that starts a job and is then killed (SIGKILL) by the test."""
    import sys, time
    from studio.jobs import JobRunner, JobSpec, JobStore

    data, standin = sys.argv[1], sys.argv[2]
    store = JobStore(data)
    runner = JobRunner(store, data, command_prefix=[sys.executable, standin]).start()
    first = runner.submit(JobSpec(kind="train", args=["train", "--behave=sleep", f"--out={data}/runs/one"],
                                  run_dir=f"{data}/runs/one"))
    second = runner.submit(JobSpec(kind="eval", args=["eval", f"--out={data}/runs/two"], run_dir=f"{data}/runs/two"))
    while store.get(first.id).state != "running":
        time.sleep(0.02)
    print(first.id, second.id, flush=True)
    time.sleep(120)
''')


def alive(pid: int) -> bool:
    """The process exists and is not a zombie waiting for a parent that will never reap it."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.fixture()
def data_dir(tmp_path) -> Path:
    return tmp_path / "data"


@pytest.fixture()
def standin(tmp_path) -> Path:
    path = tmp_path / "standin.py"
    path.write_text(STANDIN)
    return path


class Events:
    """The events a runner reported, safe to read from the test's thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._events: list[JobEvent] = []

    def __call__(self, event: JobEvent) -> None:
        with self._lock:
            self._events.append(event)

    def of(self, job_id: str, kind: str | None = None) -> list[JobEvent]:
        with self._lock:
            return [e for e in self._events if e.job_id == job_id and (kind is None or e.type == kind)]

    def states(self, job_id: str) -> list[str]:
        return [e.payload["state"] for e in self.of(job_id, "state")]


@pytest.fixture()
def events() -> Events:
    return Events()


@pytest.fixture()
def runner(data_dir, standin, events):
    store = JobStore(data_dir)
    runner = JobRunner(store, data_dir, command_prefix=[sys.executable, str(standin)], on_event=events,
                       grace_s=0.5, poll_s=0.02).start()
    yield runner
    runner.shutdown()
    store.close()


def spec(data_dir: Path, name: str, *extra: str, kind: str = "train") -> JobSpec:
    run_dir = data_dir / "runs" / name
    return JobSpec(kind=kind, args=[kind, f"--out={run_dir}", *extra], run_dir=str(run_dir), threads=1)


def pids_of(run_dir: Path, timeout_s: float = 10.0) -> list[int]:
    path = run_dir / "pids.json"
    assert poll(path.exists, timeout_s=timeout_s), "the stand-in never started its grandchild"
    return json.loads(path.read_text())


def test_a_job_goes_queued_running_done_in_its_own_niced_process_group_with_capped_threads(runner, data_dir,
                                                                                          events):
    record = runner.submit(spec(data_dir, "ok"))
    assert record.state == "queued" and record.started is None
    done = runner.wait(record.id, timeout_s=20)
    assert done.state == "done" and done.exit_code == 0 and done.last_error_line is None
    assert done.started is not None and done.ended >= done.started
    assert poll(lambda: events.states(record.id), lambda s: s == ["queued", "running", "done"]) == [
        "queued", "running", "done"]
    child = json.loads((data_dir / "runs" / "ok" / "argv.json").read_text())
    assert child["argv"][0] == "train" and child["pid"] == done.pid
    assert child["pgid"] == child["pid"] == child["sid"]  # a session and process group of its own
    assert child["nice"] >= os.nice(0) + 10
    if child["autogroup"] is not None:  # Linux shares the CPU per session first: its session is lowered too
        assert int(child["autogroup"].split("nice")[1]) >= 10, child["autogroup"]
    assert child["omp"] == "1" and child["job"] == record.id
    assert (data_dir / "runs" / "ok" / "job.log").is_file()


def test_progress_lines_become_events_and_the_latest_progress_and_result_stay_on_the_record(runner, data_dir,
                                                                                            events):
    record = runner.wait(runner.submit(spec(data_dir, "ok")).id, timeout_s=20)
    assert record.state == "done"
    progress = events.of(record.id, "progress")
    assert [e.payload["step"] for e in progress] == [1, 2, 3]
    assert "type" not in progress[0].payload and progress[0].payload["steps"] == 3
    assert [e.payload["train_loss"] for e in events.of(record.id, "epoch")] == [0.5]
    assert events.of(record.id, "result")[0].payload["epochs"] == 1
    logged = [e.payload["line"] for e in events.of(record.id, "log")]
    assert logged == ["loading 2 episodes", '{"not": "a progress line"}']  # JSON of no progress type is a log line
    assert record.progress["step"] == 3 and record.result["epochs"] == 1
    assert runner.log_tail(record.id, 10)[-3:] == ["loading 2 episodes", '{"not": "a progress line"}',
                                                  f"--- job {record.id} done (exited with code 0)"]
    log = (data_dir / "runs" / "ok" / "job.log").read_text().splitlines()  # the runner's lines bracket the child's
    assert log[0].startswith(f"--- job {record.id} started ") and log[0].endswith(" studio train --out=" + record.run_dir)
    assert log[1] == "loading 2 episodes" and len(log) == 9  # header, 7 lines of the child, footer


def test_a_second_job_waits_queued_while_the_first_runs_then_runs_after_it(runner, data_dir, tmp_path):
    release = tmp_path / "release"
    first = runner.submit(spec(data_dir, "first", "--behave=hold", f"--release={release}"))
    second = runner.submit(spec(data_dir, "second"))
    assert poll(lambda: runner.get(first.id).state, lambda s: s == "running") == "running"
    assert poll(lambda: runner.get(second.id).state, lambda s: s != "queued", timeout_s=0.5) == "queued"
    assert not (data_dir / "runs" / "second" / "argv.json").exists()
    release.touch()
    first, second = runner.wait(first.id, 20), runner.wait(second.id, 20)
    assert (first.state, second.state) == ("done", "done")
    assert second.started >= first.ended


def test_a_failed_job_keeps_its_error_line_and_its_log(runner, data_dir):
    record = runner.wait(runner.submit(spec(data_dir, "fail", "--behave=fail")).id, timeout_s=20)
    assert record.state == "failed" and record.exit_code == 2
    assert record.last_error_line == "studio train: error: no training episodes match (every live episode)"
    tail = runner.log_tail(record.id, 3)
    assert tail[0] == record.last_error_line and tail[1] == "a line after it"
    assert runner.log_tail(record.id, 1) == [f"--- job {record.id} failed (exited with code 2)"]


@pytest.mark.parametrize("mode", ["sleep", "stubborn"])
def test_cancel_ends_the_whole_process_group_and_keeps_the_run_folder(runner, data_dir, events, mode):
    """The grandchild ignores SIGTERM (and, stubborn, the child too): the group still ends, by
    SIGKILL after the grace period, and the job says cancelled."""
    record = runner.submit(spec(data_dir, mode, f"--behave={mode}"))
    child, grandchild = pids_of(data_dir / "runs" / mode)
    assert alive(child) and alive(grandchild)
    assert runner.cancel(record.id).state == "running"  # until the group is gone
    cancelled = runner.wait(record.id, timeout_s=10)
    assert cancelled.state == "cancelled"
    assert cancelled.exit_code == (-signal.SIGKILL if mode == "stubborn" else -signal.SIGTERM)
    assert poll(lambda: alive(child) or alive(grandchild), lambda a: not a) is False
    assert (data_dir / "runs" / mode / "argv.json").is_file()  # the run folder is kept
    assert poll(lambda: events.states(record.id)[-1], lambda s: s == "cancelled") == "cancelled"
    with pytest.raises(JobStateError, match="only a queued or running job can be cancelled"):
        runner.cancel(record.id)


def test_a_queued_job_is_cancelled_at_once_and_never_starts(runner, data_dir, tmp_path):
    release = tmp_path / "release"
    first = runner.submit(spec(data_dir, "first", "--behave=hold", f"--release={release}"))
    queued = runner.submit(spec(data_dir, "queued"))
    assert runner.cancel(queued.id).state == "cancelled"
    release.touch()
    assert runner.wait(first.id, 20).state == "done"
    assert not (data_dir / "runs" / "queued" / "argv.json").exists()
    with pytest.raises(UnknownJob, match="no job 'nope'"):
        runner.cancel("nope")


def test_shutdown_ends_running_children_as_interrupted_and_leaves_queued_jobs_queued(data_dir, standin):
    store = JobStore(data_dir)
    runner = JobRunner(store, data_dir, command_prefix=[sys.executable, str(standin)], grace_s=0.5,
                       poll_s=0.02).start()
    running = runner.submit(spec(data_dir, "sleep", "--behave=sleep"))
    queued = runner.submit(spec(data_dir, "later"))
    child, grandchild = pids_of(data_dir / "runs" / "sleep")
    runner.shutdown()
    record = store.get(running.id)
    assert record.state == "interrupted" and "resume it" in record.last_error_line
    assert store.get(queued.id).state == "queued"
    assert poll(lambda: alive(child) or alive(grandchild), lambda a: not a) is False
    store.close()


def test_a_restart_marks_the_job_a_killed_studio_left_running_interrupted_and_ends_its_orphans(
        data_dir, standin, tmp_path):
    server_script = tmp_path / "server.py"
    server_script.write_text(SERVER)
    import studio

    root = str(Path(studio.__file__).resolve().parents[1])  # the studio under test, wherever pytest runs
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    server = subprocess.Popen([sys.executable, str(server_script), str(data_dir), str(standin)],
                              stdout=subprocess.PIPE, text=True, env=env)
    try:
        first_id, second_id = server.stdout.readline().split()
        child, grandchild = pids_of(data_dir / "runs" / "one", timeout_s=20)
    finally:
        server.kill()  # the studio dies; its job's process group (a session of its own) lives on
        server.wait()
    assert alive(child) and alive(grandchild)
    store = JobStore(data_dir)
    assert store.get(first_id).state == "running"
    events = Events()
    runner = JobRunner(store, data_dir, command_prefix=[sys.executable, str(standin)], on_event=events,
                       grace_s=0.5, poll_s=0.02).start()
    try:
        record = store.get(first_id)
        assert record.state == "interrupted" and record.ended is not None
        assert record.last_error_line == "the studio stopped while this job ran (resume it to continue)"
        assert events.states(first_id) == ["interrupted"]
        assert poll(lambda: alive(child) or alive(grandchild), lambda a: not a) is False
        assert runner.wait(second_id, timeout_s=20).state == "done"  # the queued job ran after the restart
    finally:
        runner.shutdown()
        store.close()


def test_resume_queues_a_new_job_running_train_resume_in_the_same_run_folder(runner, data_dir):
    failed = runner.wait(runner.submit(spec(data_dir, "run", "--behave=fail")).id, timeout_s=20)
    assert failed.state == "failed"
    resumed = runner.resume(failed.id)
    run_dir = data_dir / "runs" / "run"
    assert resumed.id != failed.id and resumed.run_dir == failed.run_dir
    assert resumed.args == ["train", "--resume", f"--out={run_dir}", "--progress-jsonl", "--epochs=4"]
    assert resumed.params["resume_of"] == failed.id
    assert runner.wait(resumed.id, timeout_s=20).state == "done"
    assert json.loads((run_dir / "argv.json").read_text())["argv"] == resumed.args
    assert runner.get(failed.id).state == "failed"  # the old record keeps its history
    with pytest.raises(JobStateError, match="is done; only a failed, cancelled or interrupted"):
        runner.resume(resumed.id)
    assert runner.resume(failed.id, epochs=6).args[-1] == "--epochs=6"
    with pytest.raises(JobStateError, match="in .* already"):  # not twice into one run folder
        runner.resume(failed.id)


def test_resume_refuses_an_eval_job_and_a_run_without_last_pt(runner, data_dir):
    evaluated = runner.wait(runner.submit(spec(data_dir, "eval", kind="eval")).id, timeout_s=20)
    with pytest.raises(JobStateError, match="only a train job can be resumed"):
        runner.resume(evaluated.id)
    cancelled = runner.cancel(runner.submit(spec(data_dir, "early", "--behave=sleep")).id)
    assert runner.wait(cancelled.id, timeout_s=10).state == "cancelled"
    with pytest.raises(JobParamsError, match="no last.pt"):
        runner.resume(cancelled.id)


def test_a_run_folder_outside_the_data_folder_is_refused_and_nothing_is_queued(runner, data_dir, tmp_path):
    outside = tmp_path / "elsewhere"
    with pytest.raises(JobParamsError, match="^run_dir: .* is outside the data folder"):
        runner.submit(JobSpec(kind="train", args=["train"], run_dir=str(outside)))
    with pytest.raises(JobParamsError, match="'..' is not allowed"):
        runner.submit(JobSpec(kind="train", args=["train"], run_dir=str(data_dir / "runs" / ".." / "..")))
    with pytest.raises(JobParamsError, match="not the data folder itself"):
        runner.submit(JobSpec(kind="train", args=["train"], run_dir=str(data_dir)))
    assert runner.store.list() == []


def test_a_command_that_cannot_start_fails_with_one_line(data_dir, tmp_path):
    store = JobStore(data_dir)
    with JobRunner(store, data_dir, command_prefix=[str(tmp_path / "no-such-program")], poll_s=0.02) as runner:
        record = runner.wait(runner.submit(spec(data_dir, "x")).id, timeout_s=10)
    assert record.state == "failed" and record.last_error_line.startswith("cannot start ")
    assert "No such file" in record.last_error_line
    store.close()


def test_a_listener_that_raises_does_not_stop_the_jobs(data_dir, standin):
    def broken(event):
        raise RuntimeError("listener bug")

    store = JobStore(data_dir)
    with JobRunner(store, data_dir, command_prefix=[sys.executable, str(standin)], on_event=broken,
                   poll_s=0.02) as runner:
        assert runner.wait(runner.submit(spec(data_dir, "ok")).id, timeout_s=20).state == "done"
    store.close()
