"""The simulated caregiving world: MJCF model, sensing and the one stepping API."""

from studio.sim.types import Command, ContactReading, ImpedanceMode, Observation, WorldTruth

__all__ = ["Command", "ContactReading", "ImpedanceMode", "Observation", "World", "WorldConfig", "WorldTruth"]


def __getattr__(name: str):
    # World pulls in MuJoCo, the renderer and the impedance law: import it on first use, so
    # modules that need only the types (recording, the wire messages) stay light and
    # `import studio.sim.impedance` on its own does not meet a half-initialised package.
    if name in ("World", "WorldConfig"):
        from studio.sim import world

        return getattr(world, name)
    raise AttributeError(f"module 'studio.sim' has no attribute {name!r}")
