"""Data-parallel training (`torchrun --nproc_per_node 2 -m studio train`, gloo on this CPU): two
processes take the same optimiser steps as one process with the same global batch, only rank 0
writes the run folder, a resumed two-process run goes on from its last.pt, and a batch smaller
than the processes is refused in one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch

from policy.checkpoint import load_checkpoint
from policy.distributed import Ranks
from policy_support import one_torch_thread, two_demonstrations  # noqa: F401  (autouse fixture)

# 2 sequences a batch, 1 batch an epoch: 3 epochs are 3 optimiser steps; 40-step sequences keep it short
SETTINGS = ["--set", "batch_size=2", "--set", "sequence_steps=40", "--seed", "5", "--threads", "1"]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return two_demonstrations(tmp_path_factory.mktemp("ddp-data"), seed=33)


def _train(data_dir, out, processes: int, *extra: str, settings: list[str] = SETTINGS) -> subprocess.CompletedProcess:
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}"] \
        if processes > 1 else [sys.executable]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    return subprocess.run([*launcher, "-m", "studio", "train", "--data", str(data_dir), "--out", str(out),
                           "--json", *settings, *extra], capture_output=True, text=True, env=env, timeout=600)


@pytest.fixture(scope="module")
def runs(data_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp-runs")
    one = _train(data_dir, root / "one", 1, "--epochs", "3")
    assert one.returncode == 0, one.stderr[-2000:]
    two = _train(data_dir, root / "two", 2, "--epochs", "3")
    assert two.returncode == 0, two.stderr[-2000:]
    return root, one, two


def _softmax_fed_biases(state: dict) -> set[str]:
    """The biases of the convs that feed a spatial softmax: adding a constant to a channel does not
    change its softmax, so their true gradient is 0 and Adam (which steps ±lr whatever a gradient's
    size) turns their round-off into steps. They change nothing the model computes."""
    return {k for k in state if k.endswith("_attention.convs.2.bias")}


def test_two_processes_take_the_same_steps_as_one_with_the_same_global_batch(runs, data_dir):
    root, _, _ = runs
    one, two = load_checkpoint(root / "one" / "last.pt"), load_checkpoint(root / "two" / "last.pt")
    assert one.metadata.epoch == two.metadata.epoch == 3
    dead = _softmax_fed_biases(one.state_dict)
    assert len(dead) == 2
    differ = total = 0
    for key, a in one.state_dict.items():
        if key in dead:
            continue
        gap = (a - two.state_dict[key]).abs()
        differ += int((gap > 1e-5).sum())
        total += gap.numel()
        assert float(gap.max()) < 1e-3, key  # below half a step of Adam's 2e-3 anywhere
    assert differ <= total // 10_000  # every weight but a handful (round-off of near-zero gradients) to 1e-5
    # the two compute the same policy: the same predictions on real sequences, to 1e-5
    from policy.data import load_dataset
    from studio.episodes import EpisodeLibrary

    with EpisodeLibrary(data_dir) as library:
        dataset = load_dataset(library, library.list(), bounds=one.metadata.bounds, sequence_steps=40)
    batch = dataset.batch([0, 1])
    with torch.no_grad():
        outputs = [c.build_model()(batch.images_left, batch.image_right0, batch.joints) for c in (one, two)]
    assert float((outputs[0].joints - outputs[1].joints).abs().max()) <= 1e-5
    # and training moved them: three real steps
    rows_one = [json.loads(line) for line in (root / "one" / "log.jsonl").read_text().splitlines()]
    rows_two = [json.loads(line) for line in (root / "two" / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows_two] == [1, 2, 3]  # one row an epoch: only rank 0 logs
    for a, b in zip(rows_one, rows_two):
        assert b["train_loss"] == pytest.approx(a["train_loss"], rel=1e-5)  # the whole batch's loss, both ranks'
    assert rows_one[-1]["train_loss"] < rows_one[0]["train_loss"]


def test_only_rank_zero_prints_the_result(runs):
    _, _, two = runs
    results = [line for line in two.stdout.splitlines() if line.startswith("{")]
    assert len(results) == 1 and json.loads(results[0])["epochs"] == 3


def test_a_two_process_run_resumes_from_its_last_checkpoint(runs, data_dir):
    root, _, _ = runs
    resumed = _train(data_dir, root / "two", 2, "--resume", "--epochs", "4", settings=["--threads", "1"])
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    rows = (root / "two" / "log.jsonl").read_text().splitlines()
    assert [json.loads(r)["epoch"] for r in rows] == [1, 2, 3, 4]
    assert load_checkpoint(root / "two" / "last.pt").metadata.epoch == 4


def test_a_batch_smaller_than_the_processes_is_refused_in_one_line(data_dir, tmp_path):
    refused = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "studio",
         "train", "--data", str(data_dir), "--out", str(tmp_path / "r"), "--epochs", "1", "--set", "batch_size=1",
         "--set", "sequence_steps=40", "--threads", "1"],
        capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert refused.returncode != 0
    assert "batch_size 1 with 2 processes" in refused.stderr
    assert not (tmp_path / "r" / "last.pt").exists()


def test_each_process_gets_every_world_size_th_row_and_the_shares_cover_the_batch():
    shares = [Ranks(rank=r, world_size=3).share(7) for r in range(3)]
    assert shares == [[0, 3, 6], [1, 4], [2, 5]]
    assert sorted(sum(shares, [])) == list(range(7))
    assert Ranks(rank=2, world_size=3).share(2) == []  # a short last batch: this one joins at weight 0
    assert torch.equal(Ranks().all_reduce_sum(torch.ones(2)), torch.ones(2))  # one process: itself


def test_the_policy_bench_times_an_epoch_over_two_processes_and_rank_zero_reports(tmp_path):
    script = tmp_path / "bench_two.py"
    # each process writes its own file: two processes' lines on one stdout can interleave
    script.write_text("import json, os, sys\n"
                      "from policy import distributed\n"
                      "from studio.bench.policy import benchmark_distributed\n"
                      "out = benchmark_distributed(distributed.from_env(), sequences=4, steps=20, epochs=2)\n"
                      "open(os.path.join(sys.argv[1], 'rank' + os.environ['RANK'] + '.json'), 'w').write(json.dumps(out))\n")
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                           str(script), str(tmp_path)], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-2000:]
    results = [json.loads((tmp_path / f"rank{rank}.json").read_text()) for rank in (0, 1)]
    assert len(results) == 2 and results.count(None) == 1  # rank 1 returns nothing
    figures = next(r for r in results if r is not None)
    assert figures["processes"] == 2 and figures["batch_size"] == 2 and len(figures["epochs_timed"]) == 2
    assert figures["epoch_s"] > 0 and figures["train_seq_per_s"] == pytest.approx(4 / figures["epoch_s"], rel=1e-3)
