"""Job parameters → the `studio` command line: the CLI parses what a spec makes to the values
asked for, a job's paths never leave the data folder, and the thread cap leaves the robot a core."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from pydantic import ValidationError

from studio.commands.main import build_parser
from studio.jobs import (
    DaggerJobParams,
    EvalJobParams,
    JobError,
    JobParamsError,
    JobSpec,
    TrainJobParams,
    dagger_spec,
    eval_spec,
    job_threads,
    train_spec,
)


@pytest.fixture()
def data_dir(tmp_path):
    data = tmp_path / "data"
    (data / "runs" / "old").mkdir(parents=True)
    (data / "runs" / "old" / "best.pt").write_bytes(b"checkpoint")
    return data


def parsed(spec: JobSpec):
    return build_parser(only=spec.args[0]).parse_args(spec.args)


def test_a_train_spec_is_a_command_line_train_parses_to_the_values_asked_for(data_dir):
    params = TrainJobParams(episodes=["20250301-142210-a3f9", "b"], validation_episodes=["c"], success_only=True,
                            tags=["--weird tag", "good"], source="scripted", model="baseline",
                            init_checkpoint="runs/old/best.pt", epochs=2, seed=3, learning_rate=0.0005, threads=2)
    spec = train_spec(params, data_dir)
    args = parsed(spec)
    assert args.data == str(data_dir.resolve()) and args.out == spec.run_dir
    assert spec.run_dir.startswith(str(data_dir.resolve() / "runs" / "train-"))
    assert args.episodes == ["20250301-142210-a3f9,b"] and args.validation_episodes == ["c"]
    assert args.success_only and args.tag == ["--weird tag", "good"] and args.source == "scripted"
    assert args.model == "baseline" and args.init == str(data_dir.resolve() / "runs/old/best.pt")
    assert (args.epochs, args.seed, args.threads) == (2, 3, 2)
    assert args.overrides == ["learning_rate=0.0005"] and args.progress_jsonl and not args.json
    assert spec.params == params.model_dump(mode="json") and spec.threads == 2


def test_a_train_spec_left_to_its_defaults_names_only_the_data_run_folder_and_threads(data_dir, monkeypatch):
    monkeypatch.setenv("STUDIO_JOB_THREADS", "3")
    spec = train_spec(TrainJobParams(), data_dir)
    assert spec.args == ["train", f"--data={data_dir.resolve()}", f"--out={spec.run_dir}", "--threads=3",
                         "--progress-jsonl"]
    assert spec.threads == 3


def test_eval_and_dagger_specs_parse_to_the_values_asked_for(data_dir):
    spec = eval_spec(EvalJobParams(checkpoint=str(data_dir / "runs/old/best.pt"), trials_per_height=1,
                                   bed_heights_cm=[59, 65.5], seed=4, threads=2), data_dir)
    args = parsed(spec)
    assert str(args.checkpoint) == str(data_dir.resolve() / "runs/old/best.pt")
    assert (args.trials, args.bed_heights, args.seed, args.workers) == (1, (59.0, 65.5), 4, 2)
    assert str(args.trials_out) == os.path.join(spec.run_dir, "trials.jsonl") and args.progress_jsonl
    assert spec.threads == 1  # two trial processes of one thread each
    spec = dagger_spec(DaggerJobParams(checkpoint="runs/old/best.pt", bed_heights_cm=[59], rollouts_per_height=2,
                                       beta=0.5, seed=1), data_dir)
    args = parsed(spec)
    assert args.data == str(data_dir.resolve()) and args.bed_heights == "59"
    assert (args.rollouts, args.beta, args.seed) == (2, 0.5, 1) and args.progress_jsonl


@pytest.mark.parametrize("path,message", [
    ("../elsewhere/best.pt", "'..' is not allowed in a job's paths"),
    ("runs/../../best.pt", "'..' is not allowed"),
    ("/etc/hostname", "is outside the data folder"),
    ("runs/missing.pt", "no file at 'runs/missing.pt'"),
    ("runs/old", "no file at"),
])
def test_a_checkpoint_outside_the_data_folder_or_missing_is_refused_in_one_line_naming_its_field(data_dir, path,
                                                                                                 message):
    with pytest.raises(JobParamsError, match=message) as caught:
        train_spec(TrainJobParams(init_checkpoint=path), data_dir)
    assert caught.value.field == "init_checkpoint" and str(caught.value).startswith("init_checkpoint: ")
    assert "\n" not in str(caught.value)
    with pytest.raises(JobParamsError, match=message):
        eval_spec(EvalJobParams(checkpoint=path), data_dir)
    assert not (data_dir / "runs").joinpath("x").exists() and sorted(os.listdir(data_dir / "runs")) == ["old"]


def test_a_link_inside_the_data_folder_to_a_file_outside_is_refused(data_dir, tmp_path):
    secret = tmp_path / "secret.pt"
    secret.write_bytes(b"x")
    (data_dir / "link.pt").symlink_to(secret)
    with pytest.raises(JobParamsError, match="'link.pt' is outside the data folder"):
        eval_spec(EvalJobParams(checkpoint="link.pt"), data_dir)


def test_a_folder_the_caller_allows_can_hold_the_checkpoint_a_job_reads(data_dir, tmp_path):
    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    (shipped / "sknet.pt").write_bytes(b"x")
    spec = train_spec(TrainJobParams(init_checkpoint=str(shipped / "sknet.pt")), data_dir, read_dirs=[shipped])
    assert f"--init={shipped.resolve() / 'sknet.pt'}" in spec.args
    with pytest.raises(JobParamsError, match="outside the data folder"):
        train_spec(TrainJobParams(init_checkpoint=str(shipped / "sknet.pt")), data_dir)


def test_bad_episode_ids_and_values_are_refused_before_a_command_is_made(data_dir):
    with pytest.raises(JobParamsError, match="^episodes: invalid episode id '-rf'"):
        train_spec(TrainJobParams(episodes=["ok", "-rf"]), data_dir)
    for bad in ({"epochs": 0}, {"learning_rate": float("nan")}, {"tags": ["a,b"]}, {"source": "--x"},
                {"episodes": []}, {"model": "transformer"}, {"unknown": 1}):
        with pytest.raises(ValidationError):
            TrainJobParams(**bad)
    for bad in ({"trials_per_height": 0}, {"bed_heights_cm": [float("inf")]}, {"bed_heights_cm": []}):
        with pytest.raises(ValidationError):
            EvalJobParams(checkpoint="x.pt", **bad)
    with pytest.raises(ValidationError, match="runs `studio train`"):
        JobSpec(kind="train", args=["eval"], run_dir="/x")


def test_the_thread_cap_leaves_the_robot_a_core_unless_set(monkeypatch):
    monkeypatch.delenv("STUDIO_JOB_THREADS", raising=False)
    assert job_threads(cpu_count=2) == 1 and job_threads(cpu_count=1) == 1 and job_threads(cpu_count=16) == 15
    monkeypatch.setenv("STUDIO_JOB_THREADS", "4")
    assert job_threads(cpu_count=2) == 4
    monkeypatch.setenv("STUDIO_JOB_THREADS", "zero")
    with pytest.raises(JobError, match="STUDIO_JOB_THREADS must be a whole number of threads, at least 1"):
        job_threads()


def test_the_job_runner_loads_no_torch():
    code = "import sys, studio.jobs; print('torch' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
