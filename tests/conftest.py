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
    """A real `studio serve` on an empty library, stopped after the module."""
    from served import serve_studio

    server = serve_studio(tmp_path_factory.mktemp("episodes"))
    yield server
    server.stop()


@pytest.fixture()
def studio_api(studio_server):
    """An HTTP client of ``studio_server``, which it leaves idle before and after the test:
    control free, not recording, gizmo source, soft mode, scene reset."""
    import httpx

    def idle(client):
        holder = client.get("/api/control").json()["holder"]
        if holder:
            client.post("/api/control/release", json={"client_id": holder})
        if client.get("/api/state").json()["recording"]:
            client.post("/api/record/stop")
        client.post("/api/source", json={"source": "gizmo"})
        client.post("/api/mode", json={"mode": "soft"})
        client.post("/api/reset", json={})

    with httpx.Client(base_url=studio_server.url, headers=studio_server.auth_headers(), timeout=15.0) as client:
        idle(client)
        yield client
        idle(client)
