"""A WebSocket server on 127.0.0.1 (a free port) in its own thread, for tests of pose-stream clients."""

from __future__ import annotations

import asyncio
import threading

import studio  # noqa: F401
import mujoco

from studio.sim.world import INITIAL_JOINT_ANGLES_RAD, model_path
from studio.teleop.pose_stream import PoseStreamSource


class LoopbackServer:
    """Runs ``handler`` (and ``process_request``) from a subclass; a PoseStreamSource takes the frames.

    Use as a context manager: the port is open inside the ``with`` block and closed after it.
    """

    def __init__(self) -> None:
        self.source = PoseStreamSource(mujoco.MjModel.from_xml_path(model_path()), INITIAL_JOINT_ANGLES_RAD)
        self.port = 0
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    async def handler(self, ws) -> None:
        raise NotImplementedError

    def process_request(self, connection, request):
        return None

    def __enter__(self):
        self._thread.start()
        assert self._ready.wait(10), "the loopback server did not start"
        return self

    def __exit__(self, *exc) -> None:
        self._loop.call_soon_threadsafe(self._stop.set_result, None)
        self._thread.join(10)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/pose"

    def _run(self) -> None:
        from websockets.asyncio.server import serve

        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = self._loop.create_future()
            async with serve(self.handler, "127.0.0.1", 0, process_request=self.process_request) as server:
                self.port = server.sockets[0].getsockname()[1]
                self._ready.set()
                await self._stop

        asyncio.run(main())
