"""Reviewing recorded episodes: the 3D replay and the success checker's proposal.

Public surface::

    ReplayKinematics(bed_height_cm, placement)  # geom poses for recorded steps, no simulation
    episode_replay(data) -> Replay              # [T, ngeom, 3] / [T, ngeom, 9] for a 3D view
    propose(data) -> Proposal                   # verdict and reach->lift boundary from the file
"""

from studio.review.exceptions import ReplayError, ReviewError
from studio.review.proposal import Proposal, propose
from studio.review.replay import Replay, ReplayKinematics, episode_replay

__all__ = ["Proposal", "Replay", "ReplayError", "ReplayKinematics", "ReviewError", "episode_replay", "propose"]
