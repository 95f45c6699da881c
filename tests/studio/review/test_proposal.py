"""The success checker's proposal from a recording agrees with its verdict on the live run;
an old file without body poses gets no verdict, and says why."""

from __future__ import annotations

from studio.recording import read_episode
from studio.review import propose
from studio.review.proposal import PREDATES_CHANNEL


def test_the_proposal_from_the_file_is_the_live_verdict(live_run):
    live = live_run.episode
    labels = live_run.library.get(live.id).labels  # what `studio demo` labelled from judge() on the live run
    proposal = propose(read_episode(live_run.path, images=False))
    assert proposal.basis == "recorded"
    assert (proposal.reaching_success, proposal.lifting_success) == (live.reaching_success, live.lifting_success)
    assert proposal.success is labels.success is True
    assert proposal.boundary_step == labels.phase_boundary_step and proposal.boundary_step is not None
    assert proposal.insertion_step is not None and proposal.insertion_step < proposal.boundary_step
    assert proposal.reasons == []


def test_a_run_cut_short_before_the_lift_is_proposed_failed_as_the_live_verdict(tmp_path, record_run):
    run = record_run(tmp_path / "short", 60)
    try:
        labels = run.library.get(run.episode.id).labels
        proposal = propose(read_episode(run.path, images=False))
    finally:
        run.library.close()
    assert proposal.basis == "recorded"
    assert (proposal.success, proposal.reaching_success, proposal.lifting_success) == \
        (labels.success, run.episode.reaching_success, run.episode.lifting_success) == (False, False, False)
    assert proposal.boundary_step is None is labels.phase_boundary_step
    assert any("neck" in reason for reason in proposal.reasons) and "neck" in labels.notes


def test_a_file_without_body_poses_gets_no_verdict_and_says_why(old_file):
    proposal = propose(read_episode(old_file, images=False))
    assert proposal.basis == "unavailable"
    assert (proposal.success, proposal.reaching_success, proposal.lifting_success) == (None, None, None)
    assert proposal.boundary_step is None and proposal.insertion_step is None
    assert proposal.reasons == [PREDATES_CHANNEL] and "predates" in PREDATES_CHANNEL
