"""Policies that ship with the studio, so `studio eval` has one to drive without training.

``sknet_dagger.pt`` is the last training of ``bash scripts/headline_dagger.sh`` (iteration 13xs of
its fourth draw: nine scripted demonstrations, closed-loop relabelling, weight averaging),
re-saved without its optimiser state. README, "Headline run", gives its table;
docs/headline_run.md is the full record.
"""

from pathlib import Path

PRETRAINED_SKNET = Path(__file__).resolve().parent / "sknet_dagger.pt"
