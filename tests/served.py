"""A real studio for the server tests (imported, not collected)."""

from __future__ import annotations


def serve_studio(data_dir):
    """A real `studio serve` (HTTP, viser, control thread) on ``data_dir``, on free loopback ports;
    stop it with ``.stop()`` (module fixtures yield it)."""
    from studio.server.runner import StudioServer
    from studio.server.service import StudioConfig

    return StudioServer(StudioConfig(host="127.0.0.1", port=0, viser_port=0, data_dir=data_dir)).start()
