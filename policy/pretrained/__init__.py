"""Policies that ship with the studio, so `studio eval` has one to drive without training.

``sknet_dagger.pt`` is what ``bash scripts/headline_dagger.sh`` ends in: nine scripted
demonstrations, closed-loop relabelling and weight averaging (README, "Closed-loop
relabelling (DAgger)", gives its table and how it was made).
"""

from pathlib import Path

PRETRAINED_DIR = Path(__file__).resolve().parent
PRETRAINED_SKNET = PRETRAINED_DIR / "sknet_dagger.pt"
