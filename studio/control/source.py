"""The one interface every command source implements.

Gizmos, the IMU-style pose stream, BVH replay, the scripted demonstrator and the learned
policy all produce :class:`studio.sim.Command` through ``command(observation)``; the same
controller and the same recorder consume it. Adding a source means adding a file to ``studio/teleop/``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from studio.sim.types import Command, Observation


class CommandSource(ABC):
    """A producer of commands, polled once per control step (or per slice when live)."""

    #: name written into recordings as the episode's ``source``
    name: str = "unknown"

    def reset(self, observation: Observation) -> None:  # noqa: B027 - optional hook
        """Called with the first observation of an episode."""

    @abstractmethod
    def command(self, observation: Observation) -> Command:
        """The command to apply now, given the latest observation."""

    def done(self, observation: Observation) -> bool:
        """True when the source has nothing more to do (scripted sources); live sources never finish."""
        return False
