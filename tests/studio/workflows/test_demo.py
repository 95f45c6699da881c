"""`studio demo` labels each episode with what the success checker saw."""

from studio.episodes import EpisodeLibrary
from studio.workflows.demo import record_scripted_episodes


def test_demo_episodes_are_labelled_successful_with_the_lift_onset_as_phase_boundary(tmp_path, camera_world):
    library = EpisodeLibrary(tmp_path / "data")
    (episode,) = record_scripted_episodes(library, 1, bed_heights_cm=(65.0,), seed=4, world=camera_world)
    labels = library.get(episode.id).labels
    assert labels.success is True
    assert labels.phase_boundary_step is not None and 100 < labels.phase_boundary_step < 220


def test_a_demo_cut_short_before_the_lift_is_labelled_failed_with_reasons(tmp_path, camera_world):
    library = EpisodeLibrary(tmp_path / "data")
    (episode,) = record_scripted_episodes(library, 1, bed_heights_cm=(65.0,), seed=4, steps=60, world=camera_world)
    labels = library.get(episode.id).labels
    assert labels.success is False
    assert "neck" in labels.notes
