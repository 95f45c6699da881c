"""Policies that ship with the studio, so `studio eval` has one to drive without training.

``sknet_dagger.pt`` (the default) is round 2 of ``studio improve --start sknet_13xs.pt``: ``sknet_ft1.pt``
fine-tuned on its own relabelled rollouts of the same fresh scenes, 6 anchored epochs.
``sknet_ft1.pt`` is round 1: iteration 13xs fine-tuned the same way on 13xs's rollouts, relabelled
by the demonstrator with its descent moved toward the head. ``sknet_13xs.pt`` is their start, the
last training of ``studio headline``'s DAgger chain (iteration 13xs of its fourth draw: nine
scripted demonstrations, closed-loop relabelling, weight averaging). All are re-saved without
their optimiser state, each naming the one before as its ``init_checkpoint``.
docs/research/shipped-policy.md gives their tables; docs/research/ is the full record.
"""

from pathlib import Path

PRETRAINED_SKNET = Path(__file__).resolve().parent / "sknet_dagger.pt"
PRETRAINED_FT1 = Path(__file__).resolve().parent / "sknet_ft1.pt"
PRETRAINED_13XS = Path(__file__).resolve().parent / "sknet_13xs.pt"
