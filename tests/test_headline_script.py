"""`scripts/headline_dagger.sh` goes on after an interruption: finished steps are skipped, a
training cut off resumes from its `last.pt`, and one that cannot resume starts over; and
`scripts/headline_finetune.sh` records and trains what its header says.

The script's steps run against a stand-in `studio` on PATH that logs each call (the real
commands are tested on their own); what is checked here is which calls the script makes.
"""

import os
import subprocess
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
SCRIPT = SCRIPTS / "headline_dagger.sh"

# A stand-in for the CLI: logs its arguments; `train` leaves last.pt/best.pt in --out and
# fails after that for the run named in FAKE_CUT (an interrupted training); `train --resume`
# exits FAKE_RESUME_RC (0: resumed; otherwise refused, as for changed episodes).
FAKE_STUDIO = r"""#!/usr/bin/env bash
echo "$*" >> "$FAKE_LOG"
out=; resume=0; prev=
for a in "$@"; do
    [ "$prev" = --out ] && out=$a
    [ "$a" = --resume ] && resume=1
    prev=$a
done
case "$1" in
    train)
        [ "$resume" = 1 ] && exit "${FAKE_RESUME_RC:-0}"
        mkdir -p "$out" && touch "$out/last.pt" "$out/best.pt"
        [ "$out" = "${FAKE_CUT:-}" ] && exit 1
        exit 0 ;;
    average) touch "$out" ;;
    episodes) [ "$2" = list ] && echo '{"episodes": []}' ;;
esac
exit 0
"""


@pytest.fixture
def chain(tmp_path):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "studio"
    fake.write_text(FAKE_STUDIO)
    fake.chmod(0o755)
    out = tmp_path / "hd"
    log = tmp_path / "calls.log"

    def run(script=SCRIPT, **env):
        log.write_text("")
        full_env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "FAKE_LOG": str(log), **env}
        done = subprocess.run(["bash", str(script), str(out)], env=full_env, capture_output=True, text=True,
                              timeout=60)
        return done, log.read_text().splitlines()

    return out, run


def trainings(calls):
    return [c for c in calls if c.startswith("train ")]


def test_a_cut_off_training_resumes_from_its_last_epoch_and_finished_steps_are_skipped(chain):
    out, run = chain
    first, calls = run(FAKE_CUT=str(out / "it7"))
    assert first.returncode != 0, "the stand-in's cut-off training should stop the chain"
    assert any(f"--out {out}/it7 " in c for c in trainings(calls))
    assert not (out / ".steps" / "it7").exists() and (out / ".steps" / "it6").exists()

    second, calls = run()
    assert second.returncode == 0, second.stderr
    train_calls = trainings(calls)
    assert train_calls[0] == f"train --resume --out {out}/it7 --epochs 15"
    assert not any(f"--out {out}/it7" in c for c in train_calls[1:]), "it7 trained again after resuming"
    assert not any(f"--out {out}/it{n} " in c for c in train_calls for n in range(7)), "finished steps rerun"
    assert (out / ".steps" / "it7").exists() and (out / ".steps" / "it13xs").exists()
    assert "it6: done before, skipped" in second.stderr


def test_a_training_that_cannot_resume_starts_over_from_its_start_checkpoint(chain):
    out, run = chain
    run(FAKE_CUT=str(out / "it7"))
    leftover = out / "it7" / "epoch_0003.pt"
    leftover.touch()

    again, calls = run(FAKE_RESUME_RC="2")
    assert again.returncode == 0, again.stderr
    train_calls = trainings(calls)
    assert train_calls[0] == f"train --resume --out {out}/it7 --epochs 15"
    assert train_calls[1].startswith(f"train --init {out}/it6/last.pt --data {out}/data --out {out}/it7 --epochs 15")
    assert "it7: cannot resume; starting it over" in again.stderr
    assert not leftover.exists(), "the run that could not resume was not cleared before starting over"


def test_an_interrupted_start_policy_resumes_too(chain):
    out, run = chain
    run(FAKE_CUT=str(out / "it0"))
    again, calls = run()
    assert again.returncode == 0, again.stderr
    assert trainings(calls)[0] == f"train --resume --out {out}/it0 --epochs 100"
    assert not any(f"--out {out}/it0" in c for c in trainings(calls)[1:])


def test_the_fine_tune_drives_13xs_then_its_fine_tune_with_the_lead_over_the_same_scenes(chain):
    out, run = chain
    done, calls = run(script=SCRIPTS / "headline_finetune.sh")
    assert done.returncode == 0, done.stderr
    lead = "--torque-feedforward right --beta 0"

    def daggers(start, data):
        return [f"dagger --checkpoint {start} --data {data} --bed-heights 59,65,71 --rollouts 60 --seed 30 {lead}",
                f"dagger --checkpoint {start} --data {data} --bed-heights 59,65,71 --rollouts 30 --seed 31 "
                f"--min-along-cm 1.5 --along-side head {lead}",
                f"dagger --checkpoint {start} --data {data} --bed-heights 59,65,71 --rollouts 30 --seed 32 "
                f"--min-along-cm 1.5 --along-side feet {lead}"]

    # round 1 drives 13xs, round 2 round 1's policy, each into its own library
    start, first = "policy/pretrained/sknet_13xs.pt", f"{out}/ft1/last.pt"
    assert [c for c in calls if c.startswith("dagger ")] == daggers(start, f"{out}/data1") + daggers(first, f"{out}/data2")
    assert [c for c in calls if c.startswith("demo ")] == [
        f"demo --episodes 9 --data {out}/data{n}" if k == 0 else f"demo --episodes 3 --seed 100 --data {out}/data{n}"
        for n in (1, 2) for k in (0, 1)]
    one, two = trainings(calls)
    assert one.startswith(f"train --init {start} --data {out}/data1 --out {out}/ft1 --epochs 6 --lr 0.0005 ")
    assert two.startswith(f"train --init {first} --data {out}/data2 --out {out}/ft2 --epochs 6 --lr 0.0005 ")
    # held near the start; the checkpoints name the lead their rollouts were driven with
    assert all(t.endswith("--anchor-weight 0.05 --torque-feedforward right") for t in (one, two))
    assert (out / ".steps" / "ft2").exists()
    assert f"{out}/ft2/last.pt" in done.stderr.splitlines()[-1]  # the last line says what to evaluate

    again, calls = run(script=SCRIPTS / "headline_finetune.sh")  # finished: every step skipped
    assert again.returncode == 0 and calls == []


def test_one_round_of_the_fine_tune_stops_after_round_one_and_other_counts_are_refused(chain):
    out, run = chain
    done, calls = run(script=SCRIPTS / "headline_finetune.sh", ROUNDS="1")
    assert done.returncode == 0, done.stderr
    assert [c.split(" --out ")[1].split()[0] for c in trainings(calls)] == [f"{out}/ft1"]
    assert not any("data2" in c for c in calls) and f"{out}/ft1/last.pt" in done.stderr.splitlines()[-1]
    refused, calls = run(script=SCRIPTS / "headline_finetune.sh", ROUNDS="3")
    assert refused.returncode == 2 and "ROUNDS must be 1 or 2" in refused.stderr and calls == []
