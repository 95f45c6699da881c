"""Deliberately bad command sources for tests (they go through the normal command path)."""

import numpy as np

from studio.control.ik import ArmIK
from studio.sim import Command, ImpedanceMode
from studio.control.source import CommandSource


class HeadHitter(CommandSource):
    """Drives the left hand down onto the mannequin's head (from above, clear of the rail)."""

    name = "head_hitter"

    def __init__(self, world):
        self._world = world
        self._ik = ArmIK(world.model, "left")
        self._q = None
        self._waypoints = []

    def reset(self, observation):
        head = self._world.truth().head_pos_m
        self._waypoints = [head + [0.22, -0.05, 0.30], head + [0.08, -0.02, 0.07]]
        self._q = observation.commanded_angles_rad.copy()

    def command(self, observation):
        if self._q is None:
            self.reset(observation)
        t = observation.time_s
        target = self._waypoints[0] if t < 2.0 else self._waypoints[1]
        res = self._ik.solve(np.asarray(target), None, self._q[:7], iterations=30)
        self._q = np.concatenate([res.joint_angles_rad, self._q[7:]])
        return Command.from_array(self._q, ImpedanceMode.HARD, self.name)
