"""Shared by the episode-library tests: a folder of real recorded episodes, and a private copy of it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from studio.commands.main import main

#: steps of each demo episode (short: the library reads files, it does not judge them)
DEMO_STEPS = 12


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory) -> Path:
    """Four short scripted episodes recorded (and labelled) by the real `studio demo` command."""
    folder = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--episodes", "4", "--steps", str(DEMO_STEPS), "--bed-heights", "59,65,71",
                 "--seed", "10", "--data", str(folder)]) == 0
    return folder


@pytest.fixture
def data(tmp_path, demo_folder) -> Path:
    """A private copy of the demo folder, for tests that change it."""
    folder = tmp_path / "recordings"
    shutil.copytree(demo_folder, folder)
    return folder
