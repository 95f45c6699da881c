"""Access token and request limits, as one ASGI middleware in front of every route.

With a token configured, every HTTP request and every WebSocket handshake must carry it —
``Authorization: Bearer <token>``, ``?token=<token>``, or the ``studio_token`` cookie the
server sets when the page is opened with ``?token=`` (so the page's own requests, the
embedded 3D view and its websocket carry it without the page handling it). Anything else
is refused: HTTP 401, or the WebSocket handshake rejected (403).

The same middleware caps request bodies (413) and rate-limits API calls per client
address (429): floods get a clear error and never reach the control thread.
"""

from __future__ import annotations

import hmac
import json
import time
from http.cookies import SimpleCookie
from urllib.parse import parse_qs

from starlette.types import ASGIApp, Message, Receive, Scope, Send
from studio.server.exceptions import BodyTooLarge

TOKEN_COOKIE = "studio_token"
MAX_BODY_BYTES = 64 * 1024
API_RATE_PER_S = 50.0
API_BURST = 100.0


class TokenBucket:
    """``rate_per_s`` events per second on average, bursts up to ``burst``."""

    def __init__(self, rate_per_s: float, burst: float) -> None:
        self.rate_per_s = rate_per_s
        self.burst = burst
        self._tokens = burst
        self._last = time.monotonic()

    def allow(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate_per_s)
        self._last = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


def _token_of(scope: Scope) -> tuple[str | None, bool]:
    """The token the request carries, and whether it came in the query string."""
    headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip(), False
    query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
    if query.get("token"):
        return query["token"][0], True
    cookie = SimpleCookie()
    try:
        cookie.load(headers.get("cookie", ""))
    except Exception:  # noqa: BLE001 - a garbled cookie header is just no token
        return None, False
    if TOKEN_COOKIE in cookie:
        return cookie[TOKEN_COOKIE].value, False
    return None, False


async def _send_json(send: Send, status: int, body: dict, extra_headers: list | None = None) -> None:
    payload = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode()),
                            *(extra_headers or [])]})
    await send({"type": "http.response.body", "body": payload})


class GuardMiddleware:
    """Token check, body-size cap and API rate limit for every request.

    Args:
        app: The wrapped ASGI app.
        token: Required token, or ``None`` (loopback without a token).
    """

    def __init__(self, app: ASGIApp, token: str | None, max_body_bytes: int = MAX_BODY_BYTES,
                 api_rate_per_s: float = API_RATE_PER_S, api_burst: float = API_BURST) -> None:
        self.app = app
        self.token = token
        self.max_body_bytes = max_body_bytes
        self._rate = (api_rate_per_s, api_burst)
        self._buckets: dict[str, TokenBucket] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        set_cookie = False
        if self.token is not None:
            given, from_query = _token_of(scope)
            if given is None or not hmac.compare_digest(given.encode(), self.token.encode()):
                if scope["type"] == "websocket":
                    await send({"type": "websocket.close", "code": 1008, "reason": "missing or wrong access token"})
                    return
                await _send_json(send, 401, {"error": "missing or wrong access token: send "
                                             "'Authorization: Bearer <token>' or open the page with ?token=<token>",
                                             "code": "unauthorized"})
                return
            set_cookie = from_query and scope["type"] == "http"
        if scope["type"] == "http":
            if scope["path"].startswith("/api/") and scope["method"] != "GET" and not self._allow(scope):
                await _send_json(send, 429, {"error": f"too many requests: at most {self._rate[0]:g}/s per client",
                                             "code": "rate_limited"})
                return
            length = dict(scope.get("headers", [])).get(b"content-length", b"0")
            if not length.isdigit() or int(length) > self.max_body_bytes:
                await _send_json(send, 413, {"error": f"request body over {self.max_body_bytes} bytes "
                                             f"(content-length {length.decode('latin-1')[:20]})", "code": "too_large"})
                return
            receive = self._capped(scope, receive)
            if set_cookie:
                send = self._with_cookie(send)
        await self.app(scope, receive, send)

    def _allow(self, scope: Scope) -> bool:
        client = scope.get("client") or ("?", 0)
        bucket = self._buckets.get(client[0])
        if bucket is None:
            bucket = self._buckets[client[0]] = TokenBucket(*self._rate)
        return bucket.allow()

    def _capped(self, scope: Scope, receive: Receive) -> Receive:
        limit = self.max_body_bytes
        seen = 0

        async def capped_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return message

        return capped_receive

    def _with_cookie(self, send: Send) -> Send:
        cookie = f"{TOKEN_COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict".encode()

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie)]}
            await send(message)

        return send_with_cookie

