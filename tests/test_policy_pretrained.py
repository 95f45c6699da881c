"""The policy that ships in policy/pretrained/ loads and still does the task closed loop.

It is iteration 13xs of `scripts/headline_dagger.sh`; this guards it against a change to the world,
the command path or the inference that would leave it unable to reach and lift.
"""

import json
import subprocess
import sys

from policy.checkpoint import load_checkpoint
from policy.pretrained import PRETRAINED_SKNET


def test_the_shipped_policy_loads_as_a_weights_only_sknet_checkpoint():
    checkpoint = load_checkpoint(PRETRAINED_SKNET)
    assert checkpoint.metadata.model.kind == "sknet"
    assert checkpoint.resume == {}  # no optimiser state shipped
    checkpoint.build_model()


def test_the_shipped_policy_reaches_and_lifts_at_a_known_and_an_unknown_height():
    proc = subprocess.run(
        [sys.executable, "-m", "studio", "eval", "--checkpoint", str(PRETRAINED_SKNET), "--trials", "2",
         "--bed-heights", "62,65", "--workers", "2", "--json"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["policy"] == "sknet"
    assert [(r["bed_height_cm"], r["known"]) for r in out["results"]] == [(62, False), (65, True)]
    for row in out["results"]:
        assert row["reaching_success"] == 2 and row["lifting_success"] == 2, row
