"""The editor's web server: one :class:`~charanim_usd.edit.session.EditSession` served to one browser tab.

Starlette routes behind :class:`~charanim_usd.edit.guard.Guard` (Host, token, Origin and body checks),
served by uvicorn on 127.0.0.1 only. Every path below is under ``/s/TOKEN``:

==================  ====  ==============================================================================
``/``               GET   the page (``static/index.html``)
``/static/NAME``    GET   a file of the package's ``static/`` folder: only the files it holds when the
                          server starts are served (looked up by name, never by building a path)
``/api/image``      GET   the drawing
``/api/scene``      GET   rest mesh, contour, silhouette loop, pairs (binary, see :func:`pack`)
``/api/claim``      POST  take the session for this tab (409 while another tab holds it)
``/api/release``    POST  give it back
``/api/solve``      POST  ``{"tab"}``: the live solve of the current pairs
``/api/slide``      POST  ``{"tab", "pair", "u", "drag"}``: slide a pair; answers the live solve
``/api/live``       WS    the same slides over one WebSocket (what the page drags with): text messages
                          ``{"tab", "pair", "u", "drag", "seq"}``, binary answers (the live solve, its
                          ``seq`` echoed); slides that arrive while one is solved are coalesced (only
                          the latest is solved); a refused message gets ``{"error", "status", "seq"}``
``/api/add``        POST  ``{"tab", "u"}``: add a pair at contour parameter u
``/api/remove``     POST  ``{"tab", "pair"}``
``/api/undo``       POST  ``{"tab"}``; ``/api/redo`` likewise
``/api/figures``    POST  ``{"tab"}``: coarse IoU, folds and the problem cells of the current pairs
``/api/refit``      POST  ``{"tab"}``: the full fit (3D points for the 3D view, the fit's figures)
``/api/save``       POST  ``{"tab"}``: refit and write the fit layer; answers its path
==================  ====  ==============================================================================

Bodies are JSON objects with exactly the keys listed (types checked); anything else is a 4xx with
``{"error": message}`` and changes nothing. Binary answers are :func:`pack`'s format.
"""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import re
import secrets
import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np

from charanim_usd.core.raster import to_pixels
from charanim_usd.edit.guard import MAX_BODY, Guard
from charanim_usd.errors import CharanimError

__all__ = ["EditServer", "pack", "STATIC"]

log = logging.getLogger(__name__)

#: The page's files, shipped in the package.
STATIC = Path(__file__).resolve().parent / "static"
#: A tab that has made no request for this long loses its hold on the session.
TAB_TIMEOUT = 30.0
#: Seconds an API request waits for the session to open.
SESSION_WAIT = 120.0
_TYPES = {
    "text/javascript": (".js",),
    "text/html": (".html",),
    "text/css": (".css",),
    "text/plain": ("", ".md"),
}
_IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


def pack(meta: dict, arrays: dict) -> bytes:
    """A JSON header and little-endian arrays in one body.

    Layout: a uint32 header length L, L bytes of UTF-8 JSON ``{"meta": meta, "arrays": {name: {"dtype",
    "shape", "offset"}}}`` (padded with spaces to a multiple of 4), then each array's bytes at its offset
    from the end of the header, each padded to a multiple of 4. dtypes: ``f4``, ``u4``, ``u1``.
    """
    spec, chunks, offset = {}, [], 0
    for name, array in arrays.items():
        a = np.ascontiguousarray(array)
        kind = {"f": "f4", "u": "u4", "i": "u4", "b": "u1"}[a.dtype.kind]
        if a.dtype.itemsize == 1 and a.dtype.kind in "ub":
            kind = "u1"
        a = a.astype("<" + kind if kind != "u1" else "u1")
        data = a.tobytes()
        data += b"\0" * (-len(data) % 4)
        spec[name] = {"dtype": kind, "shape": list(a.shape), "offset": offset}
        chunks.append(data)
        offset += len(data)
    header = json.dumps({"meta": meta, "arrays": spec}).encode()
    header += b" " * (-len(header) % 4)
    return struct.pack("<I", len(header)) + header + b"".join(chunks)


class RequestError(CharanimError):
    """A request the editor refuses (status and message for the answer)."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def _fields(body: bytes, spec: dict) -> dict:
    """The JSON object ``body`` with exactly the keys of ``spec`` (name -> type or tuple of types)."""
    try:
        data = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RequestError(400, f"the body is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RequestError(422, "the body must be a JSON object")
    extra = sorted(set(data) - set(spec))
    missing = sorted(set(spec) - set(data))
    if extra or missing:
        raise RequestError(422, f"expected keys {sorted(spec)}; missing {missing}, unexpected {extra}")
    for key, kind in spec.items():
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, kind):
            raise RequestError(422, f"{key}: {value!r} has the wrong type")
    return data


class EditApp:
    """The routes of one edit session (see the module docstring); ``asgi`` is the guarded app.

    Parameters
    ----------
    session : EditSession or None
        The session; None to serve the page at once and :meth:`attach` the session when it is open
        (the API's requests wait for it, so the browser loads the page while the session loads).
    port : int
        The port the server listens on.
    token : str, optional
        The session token; random (32 bytes, URL-safe) by default.
    in_place : bool
        Save replaces the fit layer instead of writing ``NAME_edit.EXT`` beside it.
    """

    def __init__(self, session, port: int, token: str | None = None, in_place: bool = False):
        from starlette.applications import Starlette
        from starlette.routing import Route, WebSocketRoute

        self.session = None
        self._ready = threading.Event()
        self.token = token or secrets.token_urlsafe(32)
        self.in_place = in_place
        self.files = {p.relative_to(STATIC).as_posix(): p for p in STATIC.rglob("*") if p.is_file()}
        self._tab = None
        self._tab_seen = 0.0
        self._tab_lock = threading.Lock()
        index = (STATIC / "index.html").read_text()
        inline = re.findall(r"<script type=\"importmap\">(.*?)</script>", index, re.S)
        hashes = " ".join(
            f"'sha256-{base64.b64encode(hashlib.sha256(s.encode()).digest()).decode()}'" for s in inline
        )
        csp = (
            f"default-src 'self'; script-src 'self' {hashes}; img-src 'self' blob: data:; "
            f"style-src 'self'; connect-src 'self' ws://127.0.0.1:{port} ws://localhost:{port}; "
            "frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
        )
        post = [
            "solve",
            "slide",
            "add",
            "remove",
            "undo",
            "redo",
            "figures",
            "refit",
            "save",
            "claim",
            "release",
        ]
        routes = [
            Route("/", self.index, methods=["GET"]),
            Route("/static/{name:path}", self.static, methods=["GET"]),
            Route("/api/image", self.image, methods=["GET"]),
            Route("/api/scene", self.scene, methods=["GET"]),
            *[Route(f"/api/{name}", getattr(self, f"op_{name}"), methods=["POST"]) for name in post],
            WebSocketRoute("/api/live", self.live_socket),
        ]
        app = Starlette(
            routes=routes, exception_handlers={RequestError: self._error, CharanimError: self._error}
        )
        self.asgi = Guard(self._gate(app), self.token, port, csp, MAX_BODY, websockets={"/api/live"})
        if session is not None:
            self.attach(session)

    def attach(self, session) -> None:
        """Serve ``session`` from now on (the API's waiting requests go on)."""
        self.session = session
        self._ready.set()

    def _gate(self, app):
        """ASGI: requests of the API wait until a session is attached (503 after SESSION_WAIT s)."""
        import anyio

        async def gate(scope, receive, send):
            if scope["path"].startswith("/api/") and not self._ready.is_set():
                ready = await anyio.to_thread.run_sync(self._ready.wait, SESSION_WAIT)
                if not ready and scope["type"] == "websocket":
                    await send({"type": "websocket.close", "code": 1013})
                    return
                if not ready:
                    from starlette.responses import JSONResponse

                    answer = JSONResponse({"error": "the session is not open yet"}, status_code=503)
                    await answer(scope, receive, send)
                    return
            await app(scope, receive, send)

        return gate

    # ------------------------------------------------------------------------------------ answers
    async def _error(self, request, exc):
        from starlette.responses import JSONResponse

        status = getattr(exc, "status", 422)
        return JSONResponse({"error": str(exc)}, status_code=status)

    @staticmethod
    def _binary(meta: dict, arrays: dict):
        from starlette.responses import Response

        return Response(pack(meta, arrays), media_type="application/octet-stream")

    async def index(self, request):
        from starlette.responses import FileResponse

        return FileResponse(STATIC / "index.html", media_type="text/html")

    async def static(self, request):
        from starlette.responses import FileResponse

        path = self.files.get(request.path_params["name"])
        if path is None:
            raise RequestError(404, "no such file")
        kind = next((t for t, exts in _TYPES.items() if path.suffix in exts), "application/octet-stream")
        return FileResponse(path, media_type=kind)

    async def image(self, request):
        from starlette.responses import FileResponse, Response

        path = self.session.inputs.image
        kind = _IMAGE_TYPES.get(path.suffix.lower())
        if kind is not None:
            return FileResponse(path, media_type=kind)
        return Response(self._png(), media_type="image/png")

    def _png(self) -> bytes:
        """The drawing as PNG bytes, for the formats a browser does not show (made once)."""
        if not hasattr(self, "_png_bytes"):
            import tempfile

            from charanim_usd.io.image import write_image

            with tempfile.TemporaryDirectory() as tmp:
                pixels = np.clip(self.session.pixels, 0.0, 1.0)
                self._png_bytes = write_image(Path(tmp) / "drawing.png", pixels[..., :4]).read_bytes()
        return self._png_bytes

    def _px(self, xy: np.ndarray) -> np.ndarray:
        return to_pixels(xy, self.session.contour.pixel_to_stage)

    def _state(self) -> dict:
        s = self.session
        return {"version": s.version, "pairs": s.pair_list(), "canUndo": s.can_undo, "canRedo": s.can_redo}

    async def scene(self, request):
        from starlette.concurrency import run_in_threadpool

        s = self.session
        front, faces = s.front, s.faces
        is_front = s.figures.front
        meta = {
            **self._state(),
            "width": int(s.contour.resolution[0]),
            "height": int(s.contour.resolution[1]),
            "stage": str(s.inputs.stage),
            "image": s.inputs.image.name,
            "saveTo": str(s.inputs.fit_layer if self.in_place else _edited(s)),
            "grid": list(s.figures.grid),
            "cell": s.figures.cell,
        }
        arrays = {
            "rest": self._px(front[:, :2]),
            "faces": faces,
            "frontFaces": faces[is_front],
            "contour": s.contour.points_px,
            "contourU": s.contour_u,
            "loop": s.loop,
        }
        return await run_in_threadpool(self._binary, meta, arrays)

    # ------------------------------------------------------------------------------------ tabs
    def _hold(self, tab) -> None:
        """Refuse a request of a tab that does not hold the session."""
        with self._tab_lock:
            if self._tab is None or not secrets.compare_digest(str(tab), self._tab):
                raise RequestError(
                    409,
                    "another tab is editing this session (or this tab was released): reload to take it over",
                )
            self._tab_seen = time.monotonic()

    async def op_claim(self, request):
        from starlette.responses import JSONResponse

        _fields(await request.body(), {})
        with self._tab_lock:
            now = time.monotonic()
            if self._tab is not None and now - self._tab_seen < TAB_TIMEOUT:
                raise RequestError(
                    409, "another tab is editing this session; close it, or wait 30 s after closing it"
                )
            self._tab, self._tab_seen = secrets.token_urlsafe(16), now
            return JSONResponse({"tab": self._tab})

    async def op_release(self, request):
        from starlette.responses import JSONResponse

        data = _fields(await request.body(), {"tab": str})
        self._hold(data["tab"])
        with self._tab_lock:
            self._tab = None
        return JSONResponse({"released": True})

    # ------------------------------------------------------------------------------------ edits
    def _live_body(self, edit, t0: float, extra: dict | None = None) -> bytes:
        """Apply ``edit`` (or nothing), solve, and pack the live solve (:func:`pack`)."""
        if edit is not None:
            edit()
        live = self.session.solve()
        tris = self.session.faces[live.folded]
        meta = {
            **self._state(),
            **(extra or {}),
            "folds": int(live.folded.size),
            "solveMs": live.seconds * 1e3,
            "serverMs": (time.perf_counter() - t0) * 1e3,
        }
        return pack(meta, {"xy": self._px(live.xy), "folded": tris})

    async def _live(self, edit=None, t0=None):
        from starlette.concurrency import run_in_threadpool
        from starlette.responses import Response

        t0 = time.perf_counter() if t0 is None else t0
        body = await run_in_threadpool(self._live_body, edit, t0)
        return Response(body, media_type="application/octet-stream")

    async def live_socket(self, ws):
        """The page's drag channel (see the module docstring): one reader keeps only the latest slide,
        one loop solves it and sends the answer, so a slow solve never queues stale positions."""
        import asyncio

        from starlette.concurrency import run_in_threadpool
        from starlette.websockets import WebSocketDisconnect

        await ws.accept()
        slot = {"message": None, "closed": False, "at": 0.0}
        wake = asyncio.Event()

        async def reader():
            try:
                while True:
                    text = await ws.receive_text()
                    slot["message"], slot["at"] = text, time.perf_counter()
                    wake.set()
            except (WebSocketDisconnect, RuntimeError, KeyError):
                slot["closed"] = True  # a binary or malformed frame closes the channel too
                wake.set()

        task = asyncio.create_task(reader())
        spec = {"tab": str, "pair": int, "u": (int, float), "drag": int, "seq": int}
        try:
            while True:
                await wake.wait()
                wake.clear()
                if slot["closed"]:
                    return
                text, t0 = slot["message"], slot["at"]
                slot["message"] = None
                if text is None:
                    continue
                seq = None
                try:
                    data = _fields(text.encode("utf-8"), spec)
                    seq = data["seq"]
                    self._hold(data["tab"])

                    def edit(d=data):
                        self.session.slide(d["pair"], d["u"], merge_key=d["drag"])

                    body = await run_in_threadpool(self._live_body, edit, t0, {"seq": seq})
                    await ws.send_bytes(body)
                except CharanimError as exc:
                    status = getattr(exc, "status", 422)
                    await ws.send_text(json.dumps({"error": str(exc), "status": status, "seq": seq}))
        except WebSocketDisconnect:
            return
        finally:
            task.cancel()

    async def op_solve(self, request):
        self._hold(_fields(await request.body(), {"tab": str})["tab"])
        return await self._live()

    async def op_slide(self, request):
        t0 = time.perf_counter()
        data = _fields(await request.body(), {"tab": str, "pair": int, "u": (int, float), "drag": int})
        self._hold(data["tab"])
        edit = lambda: self.session.slide(data["pair"], data["u"], merge_key=data["drag"])
        return await self._live(edit, t0)

    async def op_add(self, request):
        data = _fields(await request.body(), {"tab": str, "u": (int, float)})
        self._hold(data["tab"])
        return await self._live(lambda: self.session.add(data["u"]))

    async def op_remove(self, request):
        data = _fields(await request.body(), {"tab": str, "pair": int})
        self._hold(data["tab"])
        return await self._live(lambda: self.session.remove(data["pair"]))

    async def op_undo(self, request):
        self._hold(_fields(await request.body(), {"tab": str})["tab"])
        return await self._live(self.session.undo)

    async def op_redo(self, request):
        self._hold(_fields(await request.body(), {"tab": str})["tab"])
        return await self._live(self.session.redo)

    async def op_figures(self, request):
        from starlette.concurrency import run_in_threadpool

        self._hold(_fields(await request.body(), {"tab": str})["tab"])

        def work():
            live = self.session.solve()
            fig = self.session.live_figures(live)
            meta = {"version": live.version, "iou": fig["iou"], "folds": fig["folds"]}
            return self._binary(meta, {"problems": fig["problems"]})

        return await run_in_threadpool(work)

    async def op_refit(self, request):
        from starlette.concurrency import run_in_threadpool

        self._hold(_fields(await request.body(), {"tab": str})["tab"])

        def work():
            version = self.session.version
            result = self.session.refit()
            s = self.session
            m = np.asarray(s.contour.pixel_to_stage)
            scale = float(np.hypot(m[0, 0], m[0, 1])) or 1.0
            pts = result.front_points
            xyz = np.c_[self._px(pts[:, :2]), (pts[:, 2] - result.plane_depth) / scale]
            tris = s.faces[s.figures.folded(pts[:, :2])]
            meta = {"version": version, **s.fit_figures(result)}
            return self._binary(meta, {"points": xyz, "folded": tris})

        return await run_in_threadpool(work)

    async def op_save(self, request):
        from starlette.concurrency import run_in_threadpool
        from starlette.responses import JSONResponse

        self._hold(_fields(await request.body(), {"tab": str})["tab"])
        path = await run_in_threadpool(self.session.save, None, in_place=self.in_place)
        result = self.session.refit()
        return JSONResponse({"path": str(path), **self.session.fit_figures(result)})


def _edited(session) -> Path:
    from charanim_usd.edit.session import edited_path

    return edited_path(session.inputs.fit_layer)


class EditServer:
    """uvicorn serving an :class:`EditApp` on 127.0.0.1.

    Parameters
    ----------
    session : EditSession or None
        As :class:`EditApp` (None: :meth:`attach` it later).
    port : int
        0 for any free port.
    in_place : bool
        As :class:`EditApp`.

    Attributes
    ----------
    url : str
        ``http://127.0.0.1:PORT/s/TOKEN/``: the one URL of the session.
    """

    def __init__(self, session, port: int = 0, *, in_place: bool = False, token: str | None = None):
        import uvicorn

        self.socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.socket.bind(("127.0.0.1", int(port)))
        except OSError as exc:
            self.socket.close()
            raise CharanimError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror}") from None
        self.port = self.socket.getsockname()[1]
        self.app = EditApp(session, self.port, token=token, in_place=in_place)
        self.url = f"http://127.0.0.1:{self.port}/s/{self.app.token}/"
        config = uvicorn.Config(
            self.app.asgi,
            log_level="warning",
            lifespan="off",
            access_log=False,
            ws_max_size=MAX_BODY,
            ws_per_message_deflate=False,  # the answers are float arrays: compressing them costs, saves little
        )
        self.server = uvicorn.Server(config)
        self._thread = None

    def attach(self, session) -> None:
        """Serve ``session`` (see :meth:`EditApp.attach`)."""
        self.app.attach(session)

    def wait(self) -> None:
        """Block until the server stops; Ctrl-C stops it."""
        try:
            while self._thread is not None and self._thread.is_alive():
                self._thread.join(timeout=0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def start(self) -> EditServer:
        """Serve from a background thread (for tests and scripts); returns once it accepts requests."""
        self._thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.socket]}, daemon=True
        )
        self._thread.start()
        deadline = time.monotonic() + 10.0
        while not self.server.started and time.monotonic() < deadline:
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        """Stop a server started with :meth:`start`."""
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self.socket.close()
