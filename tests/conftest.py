"""Shared fixtures: MUJOCO_GL must be set before anything imports mujoco."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def headless_world():
    """A world without cameras (physics-only tests); reset it before use."""
    from studio.sim import World, WorldConfig

    world = World(WorldConfig(render=False))
    yield world
    world.close()


@pytest.fixture(scope="session")
def camera_world():
    """A world that renders both eyes; reset it before use."""
    from studio.sim import World, WorldConfig

    world = World(WorldConfig(render=True))
    yield world
    world.close()


@pytest.fixture(scope="module")
def studio_server(tmp_path_factory):
    """A real `studio serve` (HTTP, viser, control thread) on free loopback ports, stopped after the module."""
    from studio.server.runner import StudioServer
    from studio.server.service import StudioConfig

    server = StudioServer(StudioConfig(host="127.0.0.1", port=0, viser_port=0,
                                       data_dir=tmp_path_factory.mktemp("episodes"))).start()
    yield server
    server.stop()
