"""A source pushed off its own path: :class:`PerturbedSource` adds :class:`CommandNoise` to
another source's joint targets.

Two uses: rollouts for training that visit the states just off a policy's path (noise
injection as in DART, Laskey et al., 2017: ``studio dagger --noise-rad``), and a measure of
how well a policy steers back when pushed (``studio eval --noise-rad``). The push wanders
slowly, as a disturbance or a model error would: a kick that lasted one 50 ms step only would
be filtered out by the arm's impedance.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from studio.control.source import CommandSource, LiveSourceInfo
from studio.sim.types import N_JOINTS, Command, ImpedanceMode, Observation
from studio.sim.world import CONTROL_PERIOD_S

#: the largest push std a command line may ask (~11°: well past any useful push)
MAX_NOISE_RAD = 0.2
#: the longest correlation time a command line may ask (a quarter of an episode's 13 s)
MAX_NOISE_TAU_S = 3.25
DEFAULT_NOISE_TAU_S = 0.5


class CommandNoise:
    """A perturbation of the joint targets that wanders slowly, one per joint.

    An Ornstein–Uhlenbeck process sampled every control step: n ← ρ·n + σ·√(1 − ρ²)·ε with
    ρ = exp(−Δt/τ) and ε standard normal, so each joint's push has std σ once it has run a few τ
    and stays correlated over about τ. It starts at 0 and :meth:`reset` replays the same draws
    (the seed fixes them, so a scene's push is reproducible).

    Args:
        std_rad: σ, the stationary std of each joint's push.
        tau_s: τ, its correlation time.
        seed: Seeds the draws.
        joints: How many joint targets it perturbs.
        period_s: Δt, the control period.
    """

    def __init__(self, std_rad: float, tau_s: float, seed: int, joints: int = N_JOINTS,
                 period_s: float = CONTROL_PERIOD_S) -> None:
        if not (std_rad >= 0 and tau_s > 0):  # also refuses NaN
            raise ValueError(f"noise needs std >= 0 and a correlation time > 0, got {std_rad}, {tau_s}")
        self.std_rad, self.tau_s, self.seed, self.joints = std_rad, tau_s, seed, joints
        self.rho = float(np.exp(-period_s / tau_s))
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._value = np.zeros(self.joints)

    def sample(self) -> np.ndarray:
        """The next step's push, rad per joint."""
        step = self.std_rad * np.sqrt(1.0 - self.rho**2)
        self._value = self.rho * self._value + step * self._rng.standard_normal(self.joints)
        return self._value.copy()


class PerturbedSource(CommandSource):
    """``source``'s command with a :class:`CommandNoise` push added to its joint targets.

    The impedance mode and the source name are the wrapped source's (a perturbed policy's
    episode is still that policy's), and so is every other attribute it has (a scripted
    source's ``phase``, a policy's ``last_step``); :meth:`reset` starts the push from 0 again.
    The push takes one sample per :meth:`command` call, i.e. per ``ControlLoop.step`` (50 ms):
    its correlation time holds for stepped episodes (eval, dagger), not for a live source
    polled every 10 ms slice.
    """

    def __init__(self, source: CommandSource, noise: CommandNoise) -> None:
        self.source, self.noise = source, noise
        self.name = source.name

    def __getattr__(self, attribute: str):
        # only reached for what this wrapper lacks; "source" itself is never looked up there
        # (guards an unpickled, not yet initialised instance against endless recursion)
        if attribute == "source":
            raise AttributeError(attribute)
        return getattr(self.source, attribute)

    # CommandSource's own defaults would shadow __getattr__: what the wrapped source offers is passed on
    @property
    def phase(self) -> str | None:  # type: ignore[override]
        return self.source.phase

    @property
    def live(self) -> LiveSourceInfo:  # type: ignore[override]
        return self.source.live

    def set_operator_mode(self, mode: ImpedanceMode) -> None:
        self.source.set_operator_mode(mode)

    def take_input(self) -> dict[str, Any] | None:
        return self.source.take_input()

    def pop_latencies_s(self) -> list[float]:
        return self.source.pop_latencies_s()

    def live_status(self) -> dict[str, Any]:
        return self.source.live_status()

    def reset(self, observation: Observation) -> None:
        self.source.reset(observation)
        self.noise.reset()

    def command(self, observation: Observation) -> Command:
        inner = self.source.command(observation)
        return Command.from_array(inner.as_array() + self.noise.sample(), inner.impedance_mode, inner.source)

    def done(self, observation: Observation) -> bool:
        return self.source.done(observation)


class NoiseSettings(BaseModel):
    """The push a run asks for, shared by ``studio eval``'s and ``studio dagger``'s settings.

    Attributes:
        noise_rad: σ of each joint's push (:class:`CommandNoise`; 0: none).
        noise_tau_s: Its correlation time τ.
    """

    noise_rad: float = Field(default=0.0, ge=0.0, le=MAX_NOISE_RAD)
    noise_tau_s: float = Field(default=DEFAULT_NOISE_TAU_S, gt=0.0, le=MAX_NOISE_TAU_S)

    @property
    def pushed(self) -> bool:
        return self.noise_rad > 0

    def push(self, source: CommandSource, seed: int) -> CommandSource:
        """``source`` pushed as asked, the push seeded by ``seed`` (``source`` itself when no push is asked)."""
        if not self.pushed:
            return source
        return PerturbedSource(source, CommandNoise(self.noise_rad, self.noise_tau_s, seed))

    def push_settings(self) -> "NoiseSettings | None":
        """The push alone (e.g. for a report), or None when none is asked."""
        return NoiseSettings(noise_rad=self.noise_rad, noise_tau_s=self.noise_tau_s) if self.pushed else None
