"""The simulated caregiving world: MJCF model, sensing and the one stepping API."""

from studio.sim.types import Command, ContactReading, ImpedanceMode, Observation, WorldTruth
from studio.sim.world import World, WorldConfig

__all__ = ["Command", "ContactReading", "ImpedanceMode", "Observation", "World", "WorldConfig", "WorldTruth"]
