"""A recording process killed with SIGKILL mid-episode loses at most the last second, and the
next `studio episodes list` recovers the file (status `recovered`), keeping the original."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from studio.recording import is_complete, read_episode

# `studio demo`'s own code path, printing each recorded step so the test knows how far it got
_RECORDER = textwrap.dedent("""
    import sys
    from studio.episodes import EpisodeLibrary
    from studio.workflows.demo import record_scripted_episodes

    def on_step(episode, step):
        print(step, flush=True)

    record_scripted_episodes(EpisodeLibrary(sys.argv[1]), 1, [65.0], seed=3, steps=260, on_step=on_step)
""")
KILL_AFTER_STEPS = 120
ONE_SECOND_STEPS = 20


def _studio(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studio", *args], capture_output=True, text=True, timeout=120)


def test_sigkill_mid_episode_loses_at_most_one_second_and_is_recovered(tmp_path: Path):
    data = tmp_path / "recordings"
    proc = subprocess.Popen([sys.executable, "-c", _RECORDER, str(data)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    steps_recorded, deadline = 0, time.monotonic() + 90
    try:
        while steps_recorded < KILL_AFTER_STEPS:
            assert time.monotonic() < deadline, "the recording subprocess made no progress"
            ready, _, _ = select.select([proc.stdout], [], [], 1.0)
            if ready:
                line = proc.stdout.readline()
                assert line, f"recorder exited early: {proc.stderr.read()}"
                steps_recorded = int(line)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL

    (killed,) = list(data.glob("*.mcap"))
    assert not is_complete(killed)
    truncated_bytes = killed.read_bytes()

    listing = _studio("episodes", "list", "--json", "--data", str(data))
    assert listing.returncode == 0, listing.stderr
    assert "recovered" in listing.stderr  # one line telling the user
    (episode,) = json.loads(listing.stdout)["episodes"]
    assert episode["id"] == killed.stem
    assert episode["status"] == "recovered"
    assert episode["steps"] >= steps_recorded - ONE_SECOND_STEPS

    # the recovered file is complete and indexed; the truncated original is kept byte for byte
    assert is_complete(killed)
    data_back = read_episode(killed)
    assert data_back.status == "recovered" and data_back.steps == episode["steps"]
    assert list(data_back.step) == list(range(1, data_back.steps + 1))
    (partial,) = list((data / "recovered").iterdir())
    assert partial.read_bytes() == truncated_bytes

    again = _studio("episodes", "list", "--json", "--data", str(data))
    assert json.loads(again.stdout)["episodes"] == [episode]
    assert "recovered" not in again.stderr  # recovered once, not on every start
