"""Token mode: the viser client and its websocket through this (authenticated) port, at ``/viser/``.

Viser binds loopback only; with a token the page cannot reach it directly, so its page and
websocket come through here, behind the same guard as every other route.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import viser
from fastapi import APIRouter, WebSocket
from fastapi.responses import HTMLResponse

from studio.server.routes.client_id import CLIENT_ID_RE
from studio.server.scene import viser_client_path
from studio.server.service import StudioService


def viser_proxy_router(service: StudioService) -> APIRouter:
    import websockets

    router = APIRouter()
    client_html = Path(viser.__file__).parent / "client" / "build" / "index.html"

    @router.get("/viser/", include_in_schema=False)
    def viser_client() -> HTMLResponse:
        return HTMLResponse(client_html.read_bytes())

    @router.websocket("/viser/ws/{client_id}")
    async def viser_ws(ws: WebSocket, client_id: str) -> None:
        if not CLIENT_ID_RE.match(client_id):
            await ws.close(code=1008, reason="bad client id")
            return
        upstream_url = f"ws://127.0.0.1:{service.viser_port}{viser_client_path(client_id)}"
        protocols = ws.scope.get("subprotocols") or []
        async with websockets.connect(upstream_url, subprotocols=protocols, max_size=None,
                                      compression=None) as upstream:
            await ws.accept(subprotocol=upstream.subprotocol)

            async def down() -> None:
                async for data in upstream:
                    if isinstance(data, bytes):
                        await ws.send_bytes(data)
                    else:
                        await ws.send_text(data)

            async def up() -> None:
                while True:
                    message = await ws.receive()
                    if message["type"] == "websocket.disconnect":
                        return
                    data = message.get("bytes")
                    await upstream.send(data if data is not None else message.get("text", ""))

            tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
            try:
                await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for task in tasks:
                    task.cancel()

    return router
