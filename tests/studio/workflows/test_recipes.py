"""`studio headline` goes on after an interruption: finished steps are skipped, a training cut off
resumes from its `last.pt`, and one that cannot resume starts over; and `studio improve` records
and trains what its recipe says (studio/workflows/headline.py).

The recipes' steps run against a stand-in `studio` (``STUDIO_RECIPE_COMMAND``) that logs each
call (the real commands are tested on their own); what is checked here is which calls the
recipes make, in what order, with which options. One test runs real `studio` children.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from studio.workflows.exceptions import RecipeError
from studio.workflows.recipe import (COMMAND_ENV, Commands, LabelValidation, Recipe, run_recipe,
                                     studio_command)

ROOT = Path(__file__).resolve().parents[3]
START = "policy/pretrained/sknet_13xs.pt"  # relative: the recipes pass it on as given

# A stand-in for the CLI: logs its arguments; `train` leaves last.pt/best.pt in --out and
# fails after that for the run named in FAKE_CUT (an interrupted training); `train --resume`
# exits FAKE_RESUME_RC (0: resumed; otherwise refused, as for changed episodes).
FAKE_STUDIO = r"""#!/usr/bin/env bash
echo "$*" >> "$FAKE_LOG"
out=; data=; resume=0; prev=
for a in "$@"; do
    [ "$prev" = --out ] && out=$a
    [ "$prev" = --data ] && data=$a
    [ "$a" = --resume ] && resume=1
    prev=$a
done
case "$1" in
    train)
        [ "$resume" = 1 ] && exit "${FAKE_RESUME_RC:-0}"
        mkdir -p "$out" && touch "$out/last.pt" "$out/best.pt"
        [ "$out" = "${FAKE_CUT:-}" ] && { echo "training cut off" >&2; exit 1; }
        exit 0 ;;
    average) touch "$out" ;;
    demo|dagger) mkdir -p "$data" ;;
    episodes) [ "$2" = list ] && echo '{"episodes": []}' ;;
esac
exit 0
"""


@pytest.fixture
def chain(tmp_path):
    fake = tmp_path / "studio"
    fake.write_text(FAKE_STUDIO)
    fake.chmod(0o755)
    out = tmp_path / "hd"
    log = tmp_path / "calls.log"

    def run(*args, **env):
        """``studio ARGS --out OUT`` with the stand-in children: the result and the children's calls."""
        log.write_text("")
        full_env = {**os.environ, "PYTHONPATH": str(ROOT), COMMAND_ENV: str(fake), "FAKE_LOG": str(log), **env}
        done = subprocess.run([sys.executable, "-m", "studio", *args, "--out", str(out)], cwd=ROOT, env=full_env,
                              capture_output=True, text=True, timeout=120)
        return done, log.read_text().splitlines()

    return out, run


def trainings(calls):
    return [c for c in calls if c.startswith("train ")]


def test_a_cut_off_training_resumes_from_its_last_epoch_and_finished_steps_are_skipped(chain):
    out, run = chain
    first, calls = run("headline", FAKE_CUT=str(out / "it7"))
    assert first.returncode == 2, "the stand-in's cut-off training should stop the chain"
    # one line: which step, which command, its last words and where the rest of its output is
    error = first.stderr.splitlines()[-1]
    assert error.startswith(f"studio headline: error: step it7: `studio train --init {out}/it6/last.pt")
    assert "exited 1 (training cut off)" in error and f"{out}/logs/it7.log" in error
    assert any(f"--out {out}/it7 " in c for c in trainings(calls))
    assert not (out / ".steps" / "it7").exists() and (out / ".steps" / "it6").exists()

    second, calls = run("headline")
    assert second.returncode == 0, second.stderr
    train_calls = trainings(calls)
    assert train_calls[0] == f"train --resume --out {out}/it7 --epochs 15"
    assert not any(f"--out {out}/it7" in c for c in train_calls[1:]), "it7 trained again after resuming"
    assert not any(f"--out {out}/it{n} " in c for c in train_calls for n in range(7)), "finished steps rerun"
    assert (out / ".steps" / "it7").exists() and (out / ".steps" / "it13xs").exists()
    assert "it6: done before, skipped" in second.stderr
    # the chain goes on into the improve rounds from 13xs, in the same folder
    assert (out / ".steps" / "ft2").exists()
    assert f"{out}/ft2/last.pt" in second.stdout.splitlines()[-1]


def test_a_training_that_cannot_resume_starts_over_from_its_start_checkpoint(chain):
    out, run = chain
    run("headline", FAKE_CUT=str(out / "it7"))
    leftover = out / "it7" / "epoch_0003.pt"
    leftover.touch()

    again, calls = run("headline", FAKE_RESUME_RC="2")
    assert again.returncode == 0, again.stderr
    train_calls = trainings(calls)
    assert train_calls[0] == f"train --resume --out {out}/it7 --epochs 15"
    assert train_calls[1].startswith(f"train --init {out}/it6/last.pt --data {out}/data --out {out}/it7 --epochs 15")
    assert "it7: cannot resume; starting it over" in again.stderr
    assert not leftover.exists(), "the run that could not resume was not cleared before starting over"


def test_an_interrupted_start_policy_resumes_too(chain):
    out, run = chain
    run("headline", FAKE_CUT=str(out / "it0"))
    again, calls = run("headline")
    assert again.returncode == 0, again.stderr
    assert trainings(calls)[0] == f"train --resume --out {out}/it0 --epochs 100"
    assert not any(f"--out {out}/it0" in c for c in trainings(calls)[1:])


def test_the_headline_chain_trains_what_the_record_says_then_improves_13xs(chain):
    out, run = chain
    done, calls = run("headline", "--threads", "1")
    assert done.returncode == 0, done.stderr
    listing = f"episodes list --data {out}/data --json"  # each recording step notes the library first
    assert calls[:4] == [f"demo --episodes 9 --data {out}/data", listing,  # (none before the folder exists)
                         f"demo --episodes 3 --seed 100 --data {out}/data", listing]
    names = [c.split(" --out ")[1].split()[0].removeprefix(f"{out}/") for c in trainings(calls)]
    assert names == ["it0", "it1", "it2", "it3", "it4", "it5b", "it6", "it7", "it9w", "it10s", "it11s", "it12",
                     "it13xs", "ft1", "ft2"]
    train_calls = trainings(calls)
    assert train_calls[0] == (f"train --model sknet --data {out}/data --out {out}/it0 --epochs 100 "
                              "--set model.temperature=0.05 --set model.joint_horizon=10 --threads 1")
    # iteration 1 starts from the start policy's best epoch, with half the demonstrator's command and none
    assert [c for c in calls if c.startswith(f"dagger --checkpoint {out}/it0/best.pt ")] == [
        f"dagger --checkpoint {out}/it0/best.pt --data {out}/data --bed-heights 59,65,71 --rollouts 4 --beta {b} "
        f"--seed 7" for b in ("0.5", "0")]
    assert f"average {out}/it9w/last.pt {out}/it10s/last.pt --out {out}/soup9_10.pt" in calls
    assert train_calls[12] == (f"train --init {out}/it12/last.pt --data {out}/data --out {out}/it13xs --epochs 12 "
                               "--set learning_rate=0.0005 --threads 1 --set loss_weights.angle_channels=[6,1.5,3,5,1,1.5,1,6,1.5,3,5,1,1.5,1]")
    assert f"dagger --checkpoint {out}/it12/last.pt --data {out}/data --bed-heights 65 --rollouts 8 --beta 0 " \
           f"--seed 22 --min-along-cm 1.5" in calls
    assert train_calls[13].startswith(f"train --init {out}/it13xs/last.pt --data {out}/data1 --out {out}/ft1 ")
    assert train_calls[13].endswith("--threads 1 --set loss_weights.angle_channels=[6,1.5,3,5,1,1.5,1,6,1.5,3,5,1,1.5,1] "
                                    "--set anchor_weight=0.05 --set drive.torque_feedforward=right")


def test_the_baseline_ablation_runs_the_same_chain_from_a_start_policy_without_sknet(chain):
    out, run = chain
    done, calls = run("headline", "--model", "baseline")
    assert done.returncode == 0, done.stderr
    train_calls = trainings(calls)
    assert train_calls[0].startswith(f"train --model baseline --data {out}/data --out {out}/it0 --epochs 100 ")
    # every later training fine-tunes from the one before, so keeps the start policy's encoder
    assert all(" --model " not in c for c in train_calls[1:]) and len(train_calls) == 15
    # the folder is the baseline's: going on with the shipped encoder is refused, nothing run
    refused, calls = run("headline")
    assert refused.returncode == 2 and calls == []
    assert "was made by `studio headline --model baseline`" in refused.stderr.splitlines()[-1]


def test_the_fine_tune_drives_13xs_then_its_fine_tune_with_the_lead_over_the_same_scenes(chain):
    out, run = chain
    done, calls = run("improve", "--start", START)
    assert done.returncode == 0, done.stderr
    lead = "--torque-feedforward right --beta 0"

    def daggers(start, data):
        return [f"dagger --checkpoint {start} --data {data} --bed-heights 59,65,71 --rollouts 60 --seed 30 {lead}",
                f"dagger --checkpoint {start} --data {data} --bed-heights 59,65,71 --rollouts 30 --seed 31 "
                f"--min-along-cm 1.5 --along-side head {lead}",
                f"dagger --checkpoint {start} --data {data} --bed-heights 59,65,71 --rollouts 30 --seed 32 "
                f"--min-along-cm 1.5 --along-side feet {lead}"]

    # round 1 drives 13xs, round 2 round 1's policy, each into its own library
    start, first = START, f"{out}/ft1/last.pt"
    assert [c for c in calls if c.startswith("dagger ")] == daggers(start, f"{out}/data1") + daggers(first, f"{out}/data2")
    assert [c for c in calls if c.startswith("demo ")] == [
        f"demo --episodes 9 --data {out}/data{n}" if k == 0 else f"demo --episodes 3 --seed 100 --data {out}/data{n}"
        for n in (1, 2) for k in (0, 1)]
    one, two = trainings(calls)
    assert one.startswith(f"train --init {start} --data {out}/data1 --out {out}/ft1 --epochs 6 --set learning_rate=0.0005 ")
    assert two.startswith(f"train --init {first} --data {out}/data2 --out {out}/ft2 --epochs 6 --set learning_rate=0.0005 ")
    assert all(" --threads 2 " in t for t in (one, two))  # the default
    # held near the start; the checkpoints name the lead their rollouts were driven with
    assert all(t.endswith("--set anchor_weight=0.05 --set drive.torque_feedforward=right") for t in (one, two))
    assert (out / ".steps" / "ft2").exists()
    assert f"{out}/ft2/last.pt" in done.stdout.splitlines()[-1]  # the last line says what to evaluate

    again, calls = run("improve", "--start", START)  # finished: every step skipped
    assert again.returncode == 0 and calls == []


def test_one_round_of_the_fine_tune_stops_after_round_one_and_other_counts_are_refused(chain):
    out, run = chain
    done, calls = run("improve", "--start", START, "--rounds", "1", "--threads", "3")
    assert done.returncode == 0, done.stderr
    assert [c.split(" --out ")[1].split()[0] for c in trainings(calls)] == [f"{out}/ft1"]
    assert " --threads 3 " in trainings(calls)[0]
    assert not any("data2" in c for c in calls) and f"{out}/ft1/last.pt" in done.stdout.splitlines()[-1]
    for rounds in ("0", "-1"):
        refused, calls = run("improve", "--start", START, "--rounds", rounds)
        assert refused.returncode == 2 and "--rounds must be at least 1" in refused.stderr and calls == []
    # a second round later goes on from the first, which is not run again
    more, calls = run("improve", "--start", START, "--rounds", "2")
    assert more.returncode == 0, more.stderr
    assert trainings(calls) and all("data1" not in c for c in calls)
    assert trainings(calls)[0].startswith(f"train --init {out}/ft1/last.pt --data {out}/data2 --out {out}/ft2 ")


def test_a_missing_start_another_start_or_bad_threads_are_refused_in_one_line(chain, tmp_path):
    out, run = chain
    text = tmp_path / "ls.txt"
    text.write_text("not a checkpoint\n")
    for args, message in ((("--start", str(tmp_path / "none.pt")), "--start"),
                          (("--start", str(text)), "--start: "),  # read before anything is recorded
                          (("--start", START, "--threads", "0"), "--threads must be at least 1")):
        refused, calls = run("improve", *args)
        assert refused.returncode == 2 and calls == []
        assert len(refused.stderr.splitlines()) == 1 and message in refused.stderr
    run("improve", "--start", START, "--rounds", "1")
    other = tmp_path / "other.pt"
    other.write_bytes((ROOT / START).read_bytes())
    # the folder's steps were driven by the first start: going on from another would mix two recipes
    refused, calls = run("improve", "--start", str(other))
    assert refused.returncode == 2 and calls == []
    assert f"was made by `studio improve --start {START}`" in refused.stderr
    refused, calls = run("headline")
    assert refused.returncode == 2 and calls == [] and "was made by `studio improve" in refused.stderr


def test_json_prints_one_line_per_finished_step_and_a_summary_last(chain):
    out, run = chain
    done, _ = run("improve", "--start", START, "--rounds", "1", "--json")
    assert done.returncode == 0, done.stderr
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    steps, summary = lines[:-1], lines[-1]
    assert [s["step"] for s in steps] == ["demos1", "validation_demos1", "validation_labels1", "anywhere1",
                                          "head_end1", "foot_end1", "ft1"]
    assert all(s["event"] == "step" and s["ran"] and s["steps"] == 7 for s in steps)
    assert [s["index"] for s in steps] == list(range(1, 8))
    assert summary == {**summary, "event": "done", "recipe": "improve", "steps": 7, "ran": 7, "skipped": 0,
                       "checkpoint": f"{out}/ft1/last.pt",
                       "evaluate": f"studio eval --checkpoint {out}/ft1/last.pt --trials 30 --json"}
    again, _ = run("improve", "--start", START, "--rounds", "1", "--json")
    lines = [json.loads(line) for line in again.stdout.splitlines()]
    assert not any(s["ran"] for s in lines[:-1]) and (lines[-1]["ran"], lines[-1]["skipped"]) == (0, 7)


def test_the_validation_labels_go_to_the_episodes_after_the_first_nine(tmp_path):
    # a stand-in library of twelve: the last three are labelled, in the order listed
    log = tmp_path / "calls.log"
    fake = tmp_path / "studio"
    ids = [f"ep{k:02d}" for k in range(12)]
    fake.write_text("#!/usr/bin/env bash\n"
                    f"echo \"$*\" >> {log}\n"
                    f"[ \"$1 $2\" = 'episodes list' ] && echo '{json.dumps({'episodes': [{'id': i} for i in ids]})}'\n"
                    "exit 0\n")
    fake.chmod(0o755)
    (tmp_path / "data").mkdir()
    recipe = Recipe("labels", tmp_path / "run", (LabelValidation("validation_labels", tmp_path / "data"),),
                    checkpoint=tmp_path / "none.pt")
    summary = run_recipe(recipe, command=[str(fake)], log=lambda _: None)
    assert summary.ran == 1
    assert log.read_text().splitlines()[1:] == [
        f"episodes label {i} --split validation --data {tmp_path / 'data'}" for i in ids[9:]]


def test_a_failed_step_leaves_no_marker_and_names_itself(tmp_path):
    failing = tmp_path / "studio"
    failing.write_text("#!/usr/bin/env bash\necho \"no such verb: $1\" >&2\nexit 3\n")
    failing.chmod(0o755)
    recipe = Recipe("r", tmp_path / "run", (Commands("first", (("nothing",),)),), checkpoint=tmp_path / "x.pt")
    with pytest.raises(RecipeError, match=r"step first: `studio nothing` exited 3 \(no such verb: nothing\)"):
        run_recipe(recipe, command=[str(failing)], log=lambda _: None)
    assert not (tmp_path / "run" / ".steps" / "first").exists()
    assert "no such verb" in (tmp_path / "run" / "logs" / "first.log").read_text()
    with pytest.raises(ValueError, match="unique"):
        Recipe("r", tmp_path, (Commands("a", ()), Commands("a", ())), checkpoint=tmp_path / "x.pt")


def test_the_child_command_is_this_interpreters_studio_unless_given(monkeypatch):
    monkeypatch.delenv(COMMAND_ENV, raising=False)
    assert studio_command() == [sys.executable, "-m", "studio"]
    monkeypatch.setenv(COMMAND_ENV, "/opt/fake studio --flag 'two words'")
    assert studio_command() == ["/opt/fake", "studio", "--flag", "two words"]


def test_real_studio_children_record_and_label_a_demonstration(tmp_path, monkeypatch):
    # the default child command, end to end: `studio demo` records, `studio episodes` lists and labels
    monkeypatch.delenv(COMMAND_ENV, raising=False)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.chdir(ROOT)
    data = tmp_path / "data"
    recipe = Recipe("real", tmp_path / "run",
                    (Commands("demo", (("demo", "--episodes", "2", "--steps", "5", "--data", str(data)),)),
                     LabelValidation("labels", data, training_episodes=1)),
                    checkpoint=tmp_path / "none.pt")
    assert run_recipe(recipe, log=lambda _: None).ran == 2
    listed = subprocess.run([sys.executable, "-m", "studio", "episodes", "list", "--data", str(data), "--json"],
                            capture_output=True, text=True, check=True, timeout=120)
    splits = [e["labels"]["split"] for e in json.loads(listed.stdout)["episodes"]]
    assert splits == [None, "validation"]


def test_a_recording_step_cut_off_and_rerun_trashes_its_partial_episodes_first(tmp_path, monkeypatch):
    # real `studio` children: the first attempt records one demonstration, then fails (a cut-off step);
    # the rerun moves that one to the trash and records the step's two, so the library holds exactly those
    monkeypatch.delenv(COMMAND_ENV, raising=False)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.chdir(ROOT)
    data, run_dir = tmp_path / "data", tmp_path / "run"
    demo = ("demo", "--steps", "5", "--data", str(data))
    cut = Recipe("real", run_dir, (Commands("demos", ((*demo, "--episodes", "1"), ("nothing",)), data),),
                 checkpoint=tmp_path / "none.pt")
    with pytest.raises(RecipeError, match="step demos"):
        run_recipe(cut, log=lambda _: None)

    def listed(*flags):
        out = subprocess.run([sys.executable, "-m", "studio", "episodes", "list", "--data", str(data), "--json", *flags],
                             capture_output=True, text=True, check=True, timeout=120).stdout
        return [e["id"] for e in json.loads(out)["episodes"]]

    partial = listed()
    assert len(partial) == 1
    lines = []
    rerun = Recipe("real", run_dir, (Commands("demos", ((*demo, "--episodes", "2"),), data),),
                   checkpoint=tmp_path / "none.pt")
    assert run_recipe(rerun, log=lines.append).ran == 1
    live = listed()
    assert len(live) == 2 and partial[0] not in live and listed("--trashed") == partial
    assert any("moving its 1 episode(s) to the trash" in line for line in lines)
    assert not (run_dir / ".steps" / "demos.before").exists() and (run_dir / ".steps" / "demos").exists()



def test_a_run_folder_that_cannot_be_made_is_refused_in_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    recipe = Recipe("r", blocker / "run", (Commands("first", (("nothing",),)),), checkpoint=tmp_path / "x.pt")
    with pytest.raises(RecipeError, match=r"--out .*/a_file/run: cannot make the run folder"):
        run_recipe(recipe, command=["false"], log=lambda _: None)
