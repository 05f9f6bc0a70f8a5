"""charanim edit's server refuses what it must (token, Host, Origin, paths, bodies, a second tab) and
changes nothing when it does; its answers are what the page reads. A real uvicorn on 127.0.0.1."""

from __future__ import annotations

import json
import socket
import struct

import numpy as np
import pytest
from edit_support import fit_bundled, folder_state

httpx = pytest.importorskip("httpx")
pytest.importorskip("starlette")
pytest.importorskip("uvicorn")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from charanim_usd.edit import EditSession
    from charanim_usd.edit.server import EditServer

    fitted = fit_bundled(tmp_path_factory.mktemp("edit_server"))
    server = EditServer(EditSession(fitted)).start()
    yield server, fitted
    server.stop()


@pytest.fixture
def client(served):
    server, _ = served
    origin = f"http://127.0.0.1:{server.port}"
    with httpx.Client(base_url=server.url, headers={"Origin": origin}, timeout=60) as c:
        yield c


@pytest.fixture
def tab(served, client):
    server, _ = served
    server.app._tab = None
    answer = client.post("api/claim", json={})
    assert answer.status_code == 200
    yield answer.json()["tab"]
    server.app._tab = None


def unpack(body: bytes):
    (n,) = struct.unpack("<I", body[:4])
    header = json.loads(body[4 : 4 + n])
    arrays = {}
    for name, spec in header["arrays"].items():
        dtype = {"f4": "<f4", "u4": "<u4", "u1": "u1"}[spec["dtype"]]
        count = int(np.prod(spec["shape"]))
        start = 4 + n + spec["offset"]
        arrays[name] = np.frombuffer(body, dtype, count, start).reshape(spec["shape"])
    return header["meta"], arrays


def raw_get(port: int, target: str, host: str | None = None) -> int:
    """Status of a GET sent byte for byte (no client normalizing the path)."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(
            f"GET {target} HTTP/1.1\r\nHost: {host or f'127.0.0.1:{port}'}\r\nConnection: close\r\n\r\n".encode()
        )
        return int(s.recv(64).split()[1])


def test_the_page_and_its_files_are_served_with_the_token(served, client):
    server, _ = served
    page = client.get("")
    assert page.status_code == 200 and "edit.js" in page.text
    assert "script-src 'self'" in page.headers["content-security-policy"]
    assert page.headers["referrer-policy"] == "no-referrer" and page.headers["cache-control"] == "no-store"
    js = client.get("static/vendor/three/three.module.js")
    assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
    assert client.get("static/vendor/three/LICENSE").status_code == 200
    assert client.get("api/image").content[:8] == b"\x89PNG\r\n\x1a\n"
    # the bare token URL redirects to the page's folder (its relative URLs need the slash)
    assert raw_get(server.port, f"/s/{server.app.token}") == 307


def test_the_scene_is_the_session_in_pixels(served, client):
    server, _ = served
    s = server.app.session
    meta, arrays = unpack(client.get("api/scene").content)
    assert (meta["width"], meta["height"]) == tuple(int(v) for v in s.contour.resolution)
    assert arrays["faces"].shape == s.faces.shape and np.array_equal(arrays["loop"], s.loop)
    assert np.allclose(arrays["contour"], s.contour.points_px, atol=1e-3)
    assert len(meta["pairs"]) == len(s.pairs.sil_pos)
    # rest points mapped to pixels: the template's top is near the drawing's top row of the contour
    assert abs(arrays["rest"][:, 1].min() - s.contour.points_px[:, 1].min()) < 0.05 * meta["height"]


@pytest.mark.parametrize(
    "target, status",
    [
        ("/", 401),
        ("/s/", 401),
        ("/api/scene", 401),
        ("/s/not-the-token/", 403),
        ("/s/not-the-token/api/scene", 403),
    ],
)
def test_requests_without_the_token_are_refused(served, target, status):
    server, _ = served
    assert raw_get(server.port, target) == status
    with httpx.Client(timeout=30) as c:
        answer = c.get(f"http://127.0.0.1:{server.port}{target}")
        assert answer.status_code == status and "token" in answer.json()["error"]


@pytest.mark.parametrize(
    "host", ["evil.example", "evil.example:{port}", "127.0.0.1:1", "localhost", "[::1]:{port}"]
)
def test_a_foreign_host_is_refused(served, host):
    server, _ = served
    assert raw_get(server.port, f"/s/{server.app.token}/", host=host.format(port=server.port)) == 403


def test_localhost_by_name_is_served(served):
    server, _ = served
    assert raw_get(server.port, f"/s/{server.app.token}/", host=f"localhost:{server.port}") == 200


@pytest.mark.parametrize(
    "name",
    [
        "../session.py",
        "..%2fsession.py",
        "%2e%2e/session.py",
        "vendor/../../session.py",
        "/etc/passwd",
        "%2fetc%2fpasswd",
        "vendor/three",
        "index.html/../../server.py",
    ],
)
def test_static_files_come_only_from_the_package_folder(served, name):
    server, _ = served
    assert raw_get(server.port, f"/s/{server.app.token}/static/{name}") == 404


def test_cross_origin_and_originless_posts_are_refused(served, client, tab):
    server, _ = served
    version = server.app.session.version
    body = {"tab": tab, "pair": 0, "u": 0.5, "drag": 1}
    for headers in ({"Origin": "http://evil.example"}, {"Origin": "null"}, {"Sec-Fetch-Site": "cross-site"}):
        assert client.post("api/slide", json=body, headers=headers).status_code == 403
    assert client.get("api/scene", headers={"Origin": "http://evil.example"}).status_code == 403
    with httpx.Client(base_url=server.url, timeout=30) as bare:  # no Origin at all
        assert bare.post("api/slide", json=body).status_code == 403
    assert server.app.session.version == version


def _slide(tab, **over):
    return {"tab": tab, "pair": 3, "u": 0.2, "drag": 1, **over}


@pytest.mark.parametrize(
    "content, status",
    [
        (b"{not json", 400),
        (b"\xff\xfe", 400),
        (b"[1, 2]", 422),
        (b'"text"', 422),
        ("missing", 422),
        ("extra", 422),
        ("u-string", 422),
        ("u-bool", 422),
        ("u-past", 422),
        ("u-one", 422),
        ("pair-big", 422),
        ("pair-float", 422),
        ("big", 413),
    ],
)
def test_bad_bodies_get_a_4xx_and_change_nothing(served, client, tab, content, status):
    server, fitted = served
    s = server.app.session
    before = (s.version, s.pair_list(), folder_state(fitted.parent))
    u5 = s.pairs.contour_u[5]
    bodies = {
        "missing": {"tab": tab, "pair": 3},
        "extra": _slide(tab, more=1),
        "u-string": _slide(tab, u="0.2"),
        "u-bool": _slide(tab, u=True),
        "u-past": _slide(tab, u=float(u5)),
        "u-one": _slide(tab, u=1.0),
        "pair-big": _slide(tab, pair=10_000),
        "pair-float": _slide(tab, pair=3.0),
        "big": _slide(tab, pad="x" * 40_000),
    }
    raw = json.dumps(bodies[content]).encode() if isinstance(content, str) else content
    answer = client.post("api/slide", content=raw, headers={"Content-Type": "application/json"})
    assert answer.status_code == status
    assert answer.json()["error"]
    assert (s.version, s.pair_list(), folder_state(fitted.parent)) == before


def test_a_chunked_body_over_the_limit_is_refused(served, client, tab):
    server, _ = served
    version = server.app.session.version

    def chunks():
        for _ in range(40):
            yield b" " * 1024

    answer = client.post("api/slide", content=chunks(), headers={"Content-Type": "application/json"})
    assert answer.status_code == 413 and server.app.session.version == version


def test_one_tab_at_a_time(served, client, tab):
    second = client.post("api/claim", json={})
    assert second.status_code == 409 and "another tab" in second.json()["error"]
    assert client.post("api/solve", json={"tab": "someone-else"}).status_code == 409
    assert client.post("api/release", json={"tab": tab}).status_code == 200
    assert client.post("api/claim", json={}).status_code == 200


def test_slide_answers_the_live_solve(served, client, tab):
    server, _ = served
    s = server.app.session
    c = s.pairs
    u = float((c.contour_u[3] + 0.25 * ((c.contour_u[4] - c.contour_u[3]) % 1.0)) % 1.0)
    meta, arrays = unpack(client.post("api/slide", json=_slide(tab, u=u)).content)
    assert meta["version"] == s.version and meta["pairs"][3]["contour"] == u
    assert meta["pairs"][3]["source"] == "user"
    from charanim_usd.core.raster import to_pixels

    live = s.solve()
    assert np.allclose(arrays["xy"], to_pixels(live.xy, s.contour.pixel_to_stage), atol=1e-3)
    assert arrays["folded"].shape == (live.folded.size, 3)
    meta, _ = unpack(client.post("api/undo", json={"tab": tab}).content)
    assert meta["pairs"][3]["contour"] != u and meta["canRedo"]


def test_refit_answers_the_fit_and_the_gate(served, client, tab):
    server, _ = served
    s = server.app.session
    meta, arrays = unpack(client.post("api/refit", json={"tab": tab}).content)
    result = s.refit()
    assert meta["version"] == s.version and meta["iou"] == result.iou and meta["folds"] == result.flipped
    assert meta["verdict"] in ("pass", "warn", "fail") and "turnedOver" in meta["gate"]
    assert arrays["points"].shape == (len(s.front), 3) and arrays["folded"].shape == (result.flipped, 3)


def _live_url(server, token=None, path="api/live") -> str:
    return f"ws://127.0.0.1:{server.port}/s/{token or server.app.token}/{path}"


@pytest.mark.parametrize(
    "case",
    ["foreign origin", "no origin", "wrong token", "no such socket", "foreign host"],
)
def test_the_drag_websocket_refuses_what_the_api_refuses(served, case):
    ws_client = pytest.importorskip("websockets.sync.client")
    from websockets.exceptions import InvalidStatus

    server, fitted = served
    before = folder_state(fitted.parent)
    own = f"http://127.0.0.1:{server.port}"
    if case == "foreign host":  # sent byte for byte: a client library writes its own Host
        with socket.create_connection(("127.0.0.1", server.port), timeout=30) as s:
            s.sendall(
                f"GET /s/{server.app.token}/api/live HTTP/1.1\r\nHost: evil.example:{server.port}\r\n"
                f"Origin: http://evil.example:{server.port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
            )
            assert int(s.recv(64).split()[1]) == 403
        assert folder_state(fitted.parent) == before
        return
    url, origin = _live_url(server), own
    if case == "foreign origin":
        origin = "http://evil.example"
    elif case == "no origin":
        origin = None
    elif case == "wrong token":
        url = _live_url(server, token="not-the-token")
    elif case == "no such socket":
        url = _live_url(server, path="api/other")
    with pytest.raises(InvalidStatus) as refused, ws_client.connect(url, origin=origin, open_timeout=30):
        pass
    assert refused.value.response.status_code == 403
    assert folder_state(fitted.parent) == before


def test_the_drag_websocket_slides_coalesces_and_refuses_bad_messages(served, tab):
    ws_client = pytest.importorskip("websockets.sync.client")

    server, _ = served
    session = server.app.session
    pairs, version = session.pair_list(), session.version
    k = 3
    lo, hi = pairs[k]["contour"], pairs[k + 1]["contour"]
    own = f"http://127.0.0.1:{server.port}"
    with ws_client.connect(_live_url(server), origin=own, open_timeout=30) as ws:
        bad = [
            "not json",
            json.dumps({"tab": tab, "pair": k, "u": 1.5, "drag": 1, "seq": 1}),  # u out of range
            json.dumps({"tab": tab, "pair": 99, "u": lo, "drag": 1, "seq": 2}),  # no such pair
            json.dumps({"tab": "other", "pair": k, "u": lo, "drag": 1, "seq": 3}),  # not the tab's
            json.dumps({"tab": tab, "pair": k, "u": lo, "drag": 1}),  # no seq
        ]
        for message, status in zip(bad, [400, 422, 422, 409, 422]):
            ws.send(message)
            answer = json.loads(ws.recv(timeout=60))
            assert answer["status"] == status and answer["error"], answer
        assert session.pair_list() == pairs and session.version == version
        # a burst of slides: every answer is a live solve of one of them, the last one's among them
        goals = [lo + (hi - lo) * f for f in (0.2, 0.3, 0.4, 0.5)]
        for i, u in enumerate(goals):
            ws.send(json.dumps({"tab": tab, "pair": k, "u": u, "drag": 7, "seq": 10 + i}))
        seen = []
        while 13 not in seen:
            meta, arrays = unpack(ws.recv(timeout=60))
            seen.append(meta["seq"])
            assert arrays["xy"].shape == (len(session.front), 2)
        assert seen == sorted(seen) and 1 <= len(seen) <= 4
        assert session.pair_list()[k]["contour"] == pytest.approx(goals[-1])
        assert session.pair_list()[k]["source"] == "user"
    session.undo()  # the burst was one drag: one undo step puts the pairs back
    assert session.pair_list() == pairs
