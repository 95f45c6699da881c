"""The one command path: source -> world -> recorder.

``ControlLoop`` is used by everything that moves the robot: ``studio demo`` and evaluation
call :meth:`ControlLoop.step` (one 50 ms control step); the live server calls
:meth:`ControlLoop.tick` every 10 ms slice, which observes and records on every fifth slice.
Both go through the same command validation, controller and recorder.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from studio.sim.types import Command, MannequinPoses, Observation
from studio.sim.world import CONTROL_PERIOD_S, SLICE_S, World
from studio.control.source import CommandSource

SLICES_PER_STEP = int(round(CONTROL_PERIOD_S / SLICE_S))


@dataclass(frozen=True)
class StepRecord:
    """Everything recorded for one control step.

    Attributes:
        observation: What the robot sensed at the end of the step.
        command: The command in force during the step (what the controller tracked).
        teleop_input: What the source received from its operator this step (a JSON-able
            dict, e.g. the last pose-stream message), or None.
        events: Discrete happenings: ``{"type": "mode", "mode": "hard"}``,
            ``{"type": "phase", "phase": "lift"}``, ``{"type": "contact", "robot_part": ..,
            "other_part": .., "state": "begin"|"end"}``.
        mannequin: The mannequin's body poses at the end of the step (what a replay shows), or
            None where the step was not made by a world.
    """

    observation: Observation
    command: Command
    teleop_input: dict[str, Any] | None = None
    events: tuple[dict[str, Any], ...] = field(default_factory=tuple)
    mannequin: MannequinPoses | None = None
    annotations: dict[str, Any] | None = None


class StepSink(Protocol):
    """Where step records go (the episode recorder)."""

    def write_step(self, record: StepRecord) -> None: ...


class ControlLoop:
    """Drives ``world`` with one source at a time and hands each step to an optional sink.

    Args:
        world: The world (the loop does not take its lock; the caller does when threaded).
        observation: The current observation (e.g. from ``world.reset()``).
    """

    def __init__(self, world: World, observation: Observation | None = None) -> None:
        self.world = world
        self.observation = observation if observation is not None else world.observe()
        self.sink: StepSink | None = None
        self._slice = 0
        self._last_command: Command = world.hold()
        self._last_mode = world.mode
        self._last_phase: str | None = None
        self._last_contacts: set[tuple[str, str]] = set()
        self._pending_input: dict[str, Any] | None = None

    # ------------------------------------------------------------- stepping
    def reset(self, observation: Observation) -> None:
        self.observation = observation
        self._slice = 0
        self._last_command = self.world.hold()
        self._last_mode = self.world.mode
        self._last_phase = None
        self._last_contacts = set()

    def note_input(self, teleop_input: dict[str, Any] | None) -> None:
        """Remember what the operator sent, written with the next step (``None``: forget it)."""
        self._pending_input = teleop_input

    def step(self, source: CommandSource) -> StepRecord:
        """One 50 ms control step with the source's command."""
        command = source.command(self.observation)
        self.observation = self.world.step(command)
        self._slice = 0
        return self._finish(command, source)

    def tick(self, source: CommandSource) -> StepRecord | None:
        """One 10 ms slice toward the source's latest command; a record every fifth slice."""
        command = source.command(self.observation)
        self.world.advance(command, SLICE_S)
        self._last_command = command
        self._slice += 1
        if self._slice < SLICES_PER_STEP:
            return None
        self._slice = 0
        self.observation = self.world.finish_step()
        return self._finish(command, source)

    def _finish(self, command: Command, source: CommandSource) -> StepRecord:
        obs = self.observation
        events: list[dict[str, Any]] = []
        if obs.impedance_mode != self._last_mode:
            events.append({"type": "mode", "mode": obs.impedance_mode.value})
            self._last_mode = obs.impedance_mode
        phase = source.phase
        if phase is not None and phase != self._last_phase:
            events.append({"type": "phase", "phase": phase})
            self._last_phase = phase
        contacts = {(c.robot_part, c.other_part) for c in obs.contacts}
        for robot_part, other in sorted(contacts - self._last_contacts):
            events.append({"type": "contact", "robot_part": robot_part, "other_part": other, "state": "begin"})
        for robot_part, other in sorted(self._last_contacts - contacts):
            events.append({"type": "contact", "robot_part": robot_part, "other_part": other, "state": "end"})
        self._last_contacts = contacts
        self._last_command = command
        record = StepRecord(obs, command, self._pending_input, tuple(events), self.world.mannequin_poses(),
                            source.step_annotations())
        self._pending_input = None
        if self.sink is not None:
            self.sink.write_step(record)
        return record
