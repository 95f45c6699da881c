"""Shared by the policy and workflow tests (imported, not collected)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Small tensors gain nothing from more threads, and on shared CI cores they stall."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def two_demonstrations(path: Path, seed: int) -> Path:
    """Record two scripted demonstrations, at 59 and 71 cm, as `studio demo` records them."""
    from studio.episodes import EpisodeLibrary
    from studio.workflows.demo import record_scripted_episodes

    with EpisodeLibrary(path) as library:
        record_scripted_episodes(library, 2, bed_heights_cm=(59.0, 71.0), seed=seed)
    return path
