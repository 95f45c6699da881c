"""Policies that ship with the studio, so `studio eval` has one to drive without training.

``sknet_dagger.pt`` (the default) is iteration 13xs fine-tuned by ``bash scripts/headline_finetune.sh``:
fresh scenes driven by 13xs, relabelled by the demonstrator with its descent moved toward the head,
6 anchored epochs. ``sknet_13xs.pt`` is its start, the last training of ``bash
scripts/headline_dagger.sh`` (iteration 13xs of its fourth draw: nine scripted demonstrations,
closed-loop relabelling, weight averaging). Both are re-saved without their optimiser state.
README, "Headline run", gives their tables; docs/headline_run.md is the full record.
"""

from pathlib import Path

PRETRAINED_SKNET = Path(__file__).resolve().parent / "sknet_dagger.pt"
PRETRAINED_13XS = Path(__file__).resolve().parent / "sknet_13xs.pt"
