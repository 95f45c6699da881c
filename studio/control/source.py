"""The one interface every command source implements, and what a live source offers.

Gizmos, the IMU-style pose stream, BVH replay, the scripted demonstrator and the learned
policy all produce :class:`studio.sim.Command` through ``command(observation)``; the same
controller and the same recorder consume it. Adding a source means adding a file to
``studio/teleop/``.

The live studio (the server's control thread) drives any of them without knowing which one it
holds: :attr:`CommandSource.live` says what the source is (operator-driven or self-driving,
calibrated or not, timed or not), and the hooks below hand over what it has to offer (the
operator's last input, input-to-command latencies, its status for the page).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

from studio.sim.types import Command, ImpedanceMode, Observation


@dataclass(frozen=True)
class LiveSourceInfo:
    """What a source offers when the live studio drives it.

    Attributes:
        operator_driven: A person drives it in real time (gizmo, pose stream): the operator's
            soft/hard key sets its mode (:meth:`CommandSource.set_operator_mode`), it takes
            over the current targets when selected, and it never finishes. ``False``: it
            drives itself (the scripted demonstrator, a policy): it switches soft/hard itself,
            starts each episode from a reset scene and a seed, and may finish.
        description: How the page names it in a refusal (``"the scripted demonstrator"``).
        needs_calibration: Commands follow the input only once the operator has calibrated;
            :meth:`CommandSource.live_status` reports ``calibrated``.
        reports_latency: :meth:`CommandSource.pop_latencies_s` measures input arrival ->
            the first command that used it.
    """

    operator_driven: bool = False
    description: str = "this source"
    needs_calibration: bool = False
    reports_latency: bool = False


class CommandSource(ABC):
    """A producer of commands, polled once per control step (or per slice when live)."""

    #: name written into recordings as the episode's ``source``
    name: str = "unknown"
    #: what the live studio may do with this source (read instead of comparing names)
    live: ClassVar[LiveSourceInfo] = LiveSourceInfo()
    #: the stage of a scripted task (``"reach"``, ``"lift"``), recorded as a phase event; None: no stages
    phase: str | None = None

    def reset(self, observation: Observation) -> None:  # noqa: B027 - optional hook
        """Called with the first observation of an episode."""

    @abstractmethod
    def command(self, observation: Observation) -> Command:
        """The command to apply now, given the latest observation."""

    def done(self, observation: Observation) -> bool:
        """True when the source has nothing more to do (scripted sources); live sources never finish."""
        return False

    # ------------------------------------------------- what a live source offers
    def set_operator_mode(self, mode: ImpedanceMode) -> None:
        """The operator's soft/hard key (operator-driven sources only).

        Raises:
            TypeError: The source decides its mode itself (``live.operator_driven`` is False).
        """
        raise TypeError(f"{self.live.description} switches soft/hard itself")

    def take_input(self) -> dict[str, Any] | None:
        """What the operator sent since the last call (JSON-able, recorded once with its step), or None."""
        return None

    def pop_latencies_s(self) -> list[float]:
        """Input arrival -> the first command that used it, seconds, since the last call (then cleared)."""
        return []

    def step_annotations(self) -> dict[str, Any] | None:
        """What the source says about the step it just commanded, recorded with it (``/policy/telemetry``:
        a policy's attention points, SKNet a / b, who drove); None: nothing."""
        return None

    def live_status(self) -> dict[str, Any]:
        """What the page shows about the source (JSON-able; ``calibrated`` when it needs calibration)."""
        return {}
