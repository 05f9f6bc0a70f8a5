"""The editor's web server checks, as one ASGI layer in front of every route.

A request reaches the editor only when all of these hold, else it is answered here and goes no further:

* it is HTTP, or a WebSocket to one of ``websockets`` (the page's live channel; any other is closed);
* its ``Host`` is the server's own address, ``127.0.0.1:PORT`` or ``localhost:PORT`` (403 otherwise: a
  page of another site whose name resolves to 127.0.0.1, DNS rebinding, sends its own name);
* its path starts with ``/s/TOKEN/`` where TOKEN is the session's random token (401 without a token,
  403 with a wrong one; compared in constant time). The token is in the path, not a cookie, so that
  the page's relative URLs (its scripts, its module imports, its API calls) all carry it, and no
  other local server on another port is ever sent it;
* an ``Origin`` header, if any, is the server's own origin, and every POST and WebSocket has one (403
  otherwise: no cross-site request; a browser always sends it on both); ``Sec-Fetch-Site: cross-site``
  is refused the same way;
* its body is at most ``max_body`` bytes (413), counted as it arrives, not only from Content-Length.

A WebSocket that fails a check is closed before it is accepted (the browser sees the handshake fail,
code 1008 to the server's side); its messages are size-limited by the server (uvicorn's ``ws_max_size``).

Every answer carries ``Cache-Control: no-store``, ``Referrer-Policy: no-referrer`` (the token never
leaves in a Referer), ``X-Content-Type-Options: nosniff``, ``X-Frame-Options: DENY`` and the page's
Content-Security-Policy (scripts from the server only).
"""

from __future__ import annotations

import json
import logging
import secrets

__all__ = ["Guard", "PREFIX", "MAX_BODY", "security_headers"]

log = logging.getLogger(__name__)

#: The token's path segment: ``/s/TOKEN/...``.
PREFIX = "/s/"
#: Largest request body accepted, bytes.
MAX_BODY = 16 * 1024


def security_headers(csp: str) -> list[tuple[bytes, bytes]]:
    """The headers every response gets (raw ASGI form)."""
    return [
        (b"cache-control", b"no-store"),
        (b"referrer-policy", b"no-referrer"),
        (b"x-content-type-options", b"nosniff"),
        (b"x-frame-options", b"DENY"),
        (b"cross-origin-resource-policy", b"same-origin"),
        (b"content-security-policy", csp.encode()),
    ]


class Guard:
    """ASGI middleware: Host, token, Origin and body-size checks (see the module docstring).

    Parameters
    ----------
    app : ASGI application
        Receives the request with the ``/s/TOKEN`` prefix removed from its path.
    token : str
        The session's token.
    port : int
        The port the server listens on (for the allowed Host and Origin values).
    csp : str
        The Content-Security-Policy of every response.
    max_body : int
        Largest request body, bytes.
    websockets : iterable of str
        The paths (after ``/s/TOKEN``) a WebSocket may be opened to.
    """

    def __init__(self, app, token: str, port: int, csp: str, max_body: int = MAX_BODY, websockets=()):
        self.app = app
        self.websockets = set(websockets)
        self.token = token
        self.hosts = {f"127.0.0.1:{port}", f"localhost:{port}"}
        self.origins = {f"http://{h}" for h in self.hosts}
        self.max_body = max_body
        self.headers = security_headers(csp)

    async def _refuse(self, send, status: int, message: str) -> None:
        body = json.dumps({"error": message}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
        await send({"type": "http.response.start", "status": status, "headers": headers + self.headers})
        await send({"type": "http.response.body", "body": body})

    def _check(self, scope) -> tuple[int, str] | None:
        """(status, message) of the first check a request fails, or None."""
        headers = {}
        for key, value in scope.get("headers", ()):
            headers.setdefault(key.decode("latin-1").lower(), value.decode("latin-1"))
        if headers.get("host") not in self.hosts:
            return 403, "refused: the Host header is not this server's address (127.0.0.1 only)"
        path = scope.get("path", "")
        if not path.startswith(PREFIX):
            return 401, "the session token is required (open the URL charanim edit printed)"
        token = path[len(PREFIX) :].split("/", 1)[0]
        if not token:
            return 401, "the session token is required (open the URL charanim edit printed)"
        if not secrets.compare_digest(token.encode(), self.token.encode()):
            return 403, "wrong session token"
        origin = headers.get("origin")
        if origin is not None and origin not in self.origins:
            return 403, "refused: cross-origin request"
        if scope["type"] == "websocket":
            if origin is None:
                return 403, "refused: a WebSocket must carry this server's Origin"
            if path[len(PREFIX) + len(self.token) :] not in self.websockets:
                return 404, "no such WebSocket"
            return None
        if scope.get("method") not in ("GET", "HEAD", "POST"):
            return 405, f"method {scope.get('method')} not allowed"
        if scope.get("method") == "POST" and origin is None:
            return 403, "refused: a POST must carry this server's Origin"
        if headers.get("sec-fetch-site") == "cross-site":
            return 403, "refused: cross-site request"
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            return 413, f"request body over {self.max_body} bytes"
        return None

    async def __call__(self, scope, receive, send):
        if scope["type"] == "lifespan":
            await self.app(scope, receive, send)
            return
        if scope["type"] not in ("http", "websocket"):
            return
        failed = self._check(scope)
        if failed is not None:
            if scope["type"] == "websocket":
                log.info("WebSocket refused: %s", failed[1])
                await send({"type": "websocket.close", "code": 1008})
            else:
                await self._refuse(send, *failed)
            return
        prefix = PREFIX + self.token
        if scope["type"] == "websocket":
            inner = dict(
                scope, path=scope["path"][len(prefix) :], root_path=scope.get("root_path", "") + prefix
            )
            inner["raw_path"] = inner["path"].encode()
            await self.app(inner, receive, send)
            return
        if scope["path"] == prefix:  # the page's relative URLs need the trailing slash
            headers = [(b"location", (prefix + "/").encode()), (b"content-length", b"0")]
            await send({"type": "http.response.start", "status": 307, "headers": headers + self.headers})
            await send({"type": "http.response.body", "body": b""})
            return
        inner = dict(
            scope, path=scope["path"][len(prefix) :] or "/", root_path=scope.get("root_path", "") + prefix
        )
        inner["raw_path"] = inner["path"].encode()
        # the body is read here, whole and counted, before any route sees it (bodies are small)
        body = bytearray()
        more = True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > self.max_body:
                await self._refuse(send, 413, f"request body over {self.max_body} bytes")
                return
        replayed = False

        async def replay():
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": bytes(body), "more_body": False}

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = dict(message, headers=list(message.get("headers", [])) + self.headers)
            await send(message)

        await self.app(inner, replay, send_with_headers)
