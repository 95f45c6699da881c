"""Run the studio: uvicorn + viser + the control thread in one process.

:class:`StudioServer` is what ``studio serve`` runs in the foreground, and what tests and
``studio bench teleop`` start in a background thread on free loopback ports.
"""

from __future__ import annotations

import socket
import sys
import threading
import time

import uvicorn

from studio.server.app import create_app
from studio.server.service import StudioConfig, StudioService

# Frames above this are refused by the websocket protocol itself (close 1009); messages
# between the pose stream's own limit and this are refused by the app with a reason.
WS_MAX_FRAME_BYTES = 1 << 20


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto=IPPROTO_TCP: asyncio sets TCP_NODELAY on accepted sockets only for those; without it
    # every keep-alive response waits ~40 ms for the client's delayed ACK (Nagle)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


class StudioServer:
    """The whole studio on ``config.host:config.port`` (0 = a free port).

    Example::

        with StudioServer(StudioConfig(port=0, viser_port=0, data_dir=tmp)) as server:
            requests.get(server.url + "/api/health")
    """

    def __init__(self, config: StudioConfig) -> None:
        self.config = config
        self.service = StudioService(config)
        self._sock: socket.socket | None = None
        self._uvicorn: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None

    # --------------------------------------------------------------- where
    @property
    def port(self) -> int:
        return self._sock.getsockname()[1] if self._sock is not None else self.config.port

    @property
    def url(self) -> str:
        host = self.config.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}"

    @property
    def token(self) -> str | None:
        return self.service.token

    def auth_headers(self) -> dict[str, str]:
        """Headers a script sends (the token, if the server requires one)."""
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def ws_url(self, path: str) -> str:
        """``ws://`` URL of one of the server's WebSockets, with the token if one is required."""
        return self.url.replace("http", "ws", 1) + path + (f"?token={self.token}" if self.token else "")

    def page_url(self) -> str:
        return self.url + "/" + (f"?token={self.token}" if self.token else "")

    # ------------------------------------------------------------ lifecycle
    def _prepare(self) -> uvicorn.Server:
        # the control thread gets the GIL back within a millisecond (default: 5 ms)
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.001))
        self._sock = _bind(self.config.host, self.config.port)
        self.service.start()
        app = create_app(self.service)
        config = uvicorn.Config(app, log_level="warning", ws_max_size=WS_MAX_FRAME_BYTES, ws_ping_interval=20.0,
                                lifespan="on", access_log=False)
        self._uvicorn = uvicorn.Server(config)
        return self._uvicorn

    def start(self, timeout_s: float = 60.0) -> "StudioServer":
        """Start in a background thread; returns once the API answers."""
        server = self._prepare()
        self._thread = threading.Thread(target=server.run, kwargs={"sockets": [self._sock]},
                                        name="studio-uvicorn", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the studio's HTTP server did not start")
            time.sleep(0.02)
        return self

    def serve_forever(self) -> None:
        """Run in the foreground until Ctrl-C (uvicorn handles the signals)."""
        server = self._prepare()
        self._announce()
        try:
            server.run(sockets=[self._sock])
        except KeyboardInterrupt:
            pass  # uvicorn re-raises the Ctrl-C it handled; stopping is the normal way out
        finally:
            self._shutdown()
        print("studio: stopped", file=sys.stderr, flush=True)

    def stop(self) -> None:
        if self._uvicorn is not None:
            self._uvicorn.should_exit = True
        if self._thread is not None:
            self._thread.join(10.0)
        self._shutdown()

    def _shutdown(self) -> None:
        self.service.stop()
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> "StudioServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _announce(self) -> None:
        lines = [f"studio: serving on {self.page_url()}",
                 f"studio: 3D view (viser) on port {self.service.viser_port}"
                 + (" via the page's /viser/ proxy (token mode)" if self.service.viser_via_proxy else ""),
                 f"studio: episodes in {self.config.data_dir}"]
        library = self.service.library
        for line in (library.notices + library.warnings) if library is not None else []:
            lines.append(f"studio: {line}")
        if self.token:
            lines.append(f"studio: access token {self.token} (every request needs it; "
                         "set STUDIO_TOKEN to choose it)")
        print("\n".join(lines), file=sys.stderr, flush=True)
