"""Truncated episode files (a crash, a full disk) are recovered, never lost, never deleted;
files still being recorded and files that are not ours are left alone."""

from __future__ import annotations

import errno
import hashlib
from pathlib import Path

import pytest
from mcap.writer import Writer

from studio.commands.main import main
from studio.episodes import EpisodeLibrary
from studio.recording import is_complete, read_episode
from studio.recording import writer as writer_module
from studio.workflows.demo import record_scripted_episodes

STEPS = 40


@pytest.fixture(scope="module")
def complete_episode(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("source")
    with EpisodeLibrary(folder) as library:
        (episode,) = record_scripted_episodes(library, 1, [65.0], seed=2, steps=STEPS)
    return episode.path


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _truncated_copy(source: Path, folder: Path, keep_bytes: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / source.name
    target.write_bytes(source.read_bytes()[:keep_bytes])
    return target


@pytest.mark.parametrize("fraction", [0.15, 0.5, 0.8, 0.999])
def test_truncated_file_is_recovered_in_place_with_the_original_kept(tmp_path, complete_episode, fraction):
    size = complete_episode.stat().st_size
    cut = _truncated_copy(complete_episode, tmp_path, int(size * fraction))
    before = read_episode(cut)  # readable even before recovery
    assert before.status == "truncated"
    original = cut.read_bytes()

    with EpisodeLibrary(tmp_path) as library:
        (summary,) = library.list()
        assert summary.status == "recovered"
        assert summary.steps == before.steps
        assert any("recovered" in line for line in library.notices)

    assert is_complete(cut)
    after = read_episode(cut)
    assert after.status == "recovered" and after.steps == before.steps
    assert (after.images_left == before.images_left).all()
    assert after.recovery.original_bytes == len(original)
    assert (tmp_path / after.recovery.partial_file).read_bytes() == original


def test_more_of_the_file_means_more_steps_recovered(tmp_path, complete_episode):
    size = complete_episode.stat().st_size
    steps = []
    for i, fraction in enumerate((0.3, 0.6, 0.9)):
        folder = tmp_path / str(i)
        _truncated_copy(complete_episode, folder, int(size * fraction))
        with EpisodeLibrary(folder) as library:
            steps.append(library.list()[0].steps)
    assert steps == sorted(steps) and steps[0] < steps[-1] < STEPS


def test_a_file_being_recorded_is_not_recovered_by_another_opener(tmp_path):
    with EpisodeLibrary(tmp_path) as recording_library:
        recorder = recording_library.new_recording(bed_height_cm=65.0, source="scripted")
        digest = _digest(recorder.path)
        with EpisodeLibrary(tmp_path) as other:  # e.g. `studio episodes list` while the server records
            assert other.list() == []
            assert other.notices == [] and other.warnings == []
        assert _digest(recorder.path) == digest
        recorder.close()
        assert [s.status for s in recording_library.list()] == ["complete"]


def test_mcap_file_not_recorded_by_the_studio_is_skipped_untouched(tmp_path):
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_message(w.register_channel("/x", "json", 0), 1, b"{}", 1)
        # no finish(): truncated too, and still not ours to rewrite
    digest = _digest(foreign)
    with EpisodeLibrary(tmp_path) as library:
        assert library.list() == []
        assert any("foreign.mcap" in line and "did not record" in line for line in library.warnings)
    assert _digest(foreign) == digest
    assert not (tmp_path / "recovered").exists()


def test_studio_demo_recovers_the_data_folder_before_recording(tmp_path, complete_episode, capsys):
    cut = _truncated_copy(complete_episode, tmp_path, complete_episode.stat().st_size // 2)
    assert main(["demo", "--episodes", "1", "--steps", "2", "--data", str(tmp_path)]) == 0
    assert "recovered" in capsys.readouterr().err
    assert read_episode(cut).status == "recovered"


def _disk_fills_after(budget_bytes: int):
    """An episode-file write that fails with ENOSPC once ``budget_bytes`` have been written."""
    real_write = writer_module._EpisodeFile.write
    written = 0

    def write(file, data) -> int:
        nonlocal written
        if written + len(data) > budget_bytes:
            raise OSError(errno.ENOSPC, "No space left on device")
        written += len(data)
        return real_write(file, data)

    return write


def test_disk_full_mid_episode_stops_with_one_line_and_keeps_the_partial_file(tmp_path, complete_episode,
                                                                               monkeypatch, capsys):
    bystander = tmp_path / complete_episode.name
    bystander.write_bytes(complete_episode.read_bytes())
    bystander_digest = _digest(bystander)
    # a few chunks into the first new episode
    monkeypatch.setattr(writer_module._EpisodeFile, "write", _disk_fills_after(60_000))

    code = main(["demo", "--episodes", "2", "--steps", "60", "--data", str(tmp_path)])

    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1
    assert "disk full" in err and "partial file is kept" in err
    new = [p for p in tmp_path.glob("*.mcap") if p.name != bystander.name]
    assert len(new) == 1  # recording stopped: the second episode never started
    partial = read_episode(new[0])
    assert partial.status == "truncated" and 0 < partial.steps < 60
    assert _digest(bystander) == bystander_digest  # nothing else touched

    monkeypatch.undo()  # space again: the next start recovers the partial file
    with EpisodeLibrary(tmp_path) as library:
        statuses = {s.id: (s.status, s.steps) for s in library.list()}
    assert statuses[new[0].stem] == ("recovered", partial.steps)
    assert statuses[bystander.stem] == ("complete", STEPS)
