"""A real `studio train` through the job runner: a 2-epoch run on two recorded demonstrations ends
done, with best.pt in its run folder and its progress, epoch and result lines seen as events."""

from __future__ import annotations

import json
import threading
from pathlib import Path

from policy_support import two_demonstrations
from studio.jobs import JobRunner, JobStore, TrainJobParams, train_spec


def test_a_two_epoch_training_job_ends_done_with_its_checkpoint_and_epoch_events(tmp_path):
    data_dir = two_demonstrations(tmp_path / "data", seed=21)
    events, lock = [], threading.Lock()

    def on_event(event):
        with lock:
            events.append(event)

    store = JobStore(data_dir)
    with JobRunner(store, data_dir, on_event=on_event, poll_s=0.05) as runner:
        spec = train_spec(TrainJobParams(epochs=2, seed=3, threads=1), data_dir)
        record = runner.wait(runner.submit(spec).id, timeout_s=240)
        tail = runner.log_tail(record.id, 20)
    store.close()
    assert record.state == "done", (record.last_error_line, tail)
    run_dir = Path(record.run_dir)
    assert run_dir.parent == (tmp_path / "data" / "runs").resolve()
    assert (run_dir / "best.pt").is_file() and (run_dir / "last.pt").is_file()
    assert [json.loads(line)["epoch"] for line in (run_dir / "log.jsonl").read_text().splitlines()] == [1, 2]
    with lock:
        by_type = {kind: [e.payload for e in events if e.type == kind] for kind in ("progress", "epoch", "result")}
    assert [row["epoch"] for row in by_type["epoch"]] == [1, 2]
    assert all("train_loss" in row and "validation_loss" in row for row in by_type["epoch"])
    last = by_type["progress"][-1]
    assert (last["epoch"], last["epochs"], last["step"]) == (2, 2, last["steps"]) and last["eta_s"] == 0
    assert by_type["result"] == [record.result] and record.result["best_checkpoint"] == str(run_dir / "best.pt")
    assert record.progress == last
    assert not any(line.startswith('{"type"') for line in tail)
