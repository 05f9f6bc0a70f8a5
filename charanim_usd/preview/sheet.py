"""The preview's contact sheet: the rest pose from three sides and frames of each motion (and a GIF).

:func:`render_preview` is what ``charanim preview`` and ``charanim run`` call; :func:`parse_size`
and :func:`parse_frames` read its command-line values. :func:`shell_views` renders the character with and without
its outline shells, what the outline line's measure compares.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from charanim_usd.errors import PreviewError
from charanim_usd.preview.camera import Camera, frame_cameras, view_matrix
from charanim_usd.preview.gif import check_writable, gif_times, write_gif
from charanim_usd.preview.gl import BACKGROUND, DEFAULT_SIZE, Renderer
from charanim_usd.preview.scene import PreviewScene, open_scene
from charanim_usd.progress import progress

__all__ = [
    "REST_VIEWS",
    "SHEET_COLOUR",
    "PreviewResult",
    "parse_frames",
    "parse_size",
    "render_preview",
    "shell_views",
    "turntable_yaws",
]

#: Colour of the gaps between tiles of the contact sheet.
SHEET_COLOUR = (0.30, 0.30, 0.32)
#: Views of the rest pose row: name and yaw about the up axis in degrees.
REST_VIEWS = (("front", 0.0), ("side", 90.0), ("back", 180.0))
#: Frames of the turntable GIF of a stage without motion, and its frame rate.
TURNTABLE_FRAMES = 24
TURNTABLE_FPS = 12.0


def parse_size(text: str) -> tuple[int, int]:
    """``'WxH'`` -> (W, H) in pixels, each in [16, 4096].

    Raises
    ------
    ValueError
        On anything else (argparse turns it into a usage error).
    """
    parts = str(text).lower().replace("*", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"size must be WIDTHxHEIGHT in pixels, e.g. 240x320 (got {text!r})")
    w, h = (int(p) for p in parts)
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ValueError(f"size {w}x{h}: width and height must be between 16 and 4096 pixels")
    return w, h


def parse_frames(text: str):
    """``'N'`` -> int N (evenly spaced frames per motion), ``'0,10,20'`` -> list of time codes.

    Raises
    ------
    ValueError
        On an empty list, a non-number, or N < 1 (or N > 64).
    """
    text = str(text).strip()
    if "," not in text:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is not None:
            if not 1 <= n <= 64:
                raise ValueError(f"--frames N must be between 1 and 64 (got {n})")
            return n
    try:
        values = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ValueError(f"--frames must be a count N or time codes like 0,10,20 (got {text!r})") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ValueError(f"--frames must be a count N or time codes like 0,10,20 (got {text!r})")
    return values


@dataclass
class PreviewResult:
    """What :func:`render_preview` produced.

    Attributes
    ----------
    png : pathlib.Path
    gif : pathlib.Path or None
    rows : list of (str, list)
        Each contact-sheet row: its label (``'rest'`` or a motion name) and its tiles (view names
        for the rest row, time codes for a motion).
    tile_size : tuple (width, height)
    sheet_size : tuple (width, height)
    gif_frames : int
    gif_fps : float
    gif_motion : str or None
        The motion of the GIF (None: a turntable of the rest pose).
    tiles_rendered : int
    render_seconds : float
        Time spent drawing and reading back tiles (all of them).
    total_seconds : float
    renderer : str
        The OpenGL renderer string.
    """

    png: Path
    gif: Path | None
    rows: list
    tile_size: tuple
    sheet_size: tuple
    gif_frames: int
    gif_fps: float
    gif_motion: str | None
    tiles_rendered: int
    render_seconds: float
    total_seconds: float
    renderer: str

    @property
    def seconds_per_tile(self) -> float:
        return self.render_seconds / max(1, self.tiles_rendered)

    def format(self) -> str:
        lines = [
            f"{self.png}: {self.sheet_size[0]}x{self.sheet_size[1]} contact sheet, tiles "
            f"{self.tile_size[0]}x{self.tile_size[1]}"
        ]
        for label, tiles in self.rows:
            lines.append(
                f"  {label}: " + ", ".join(f"{t:g}" if isinstance(t, float) else str(t) for t in tiles)
            )
        if self.gif is not None:
            what = self.gif_motion if self.gif_motion is not None else "turntable of the rest pose"
            lines.append(f"{self.gif}: {self.gif_frames} frames at {self.gif_fps:g} fps ({what})")
        lines.append(
            f"{self.tiles_rendered} tiles in {self.render_seconds:.2f} s "
            f"({1000 * self.seconds_per_tile:.1f} ms each) on {self.renderer}; total {self.total_seconds:.2f} s"
        )
        return "\n".join(lines)


def _even_times(times, n: int) -> list:
    """``n`` time codes evenly spaced from the first of ``times`` to the last."""
    if n == 1:
        return [float(times[0])]
    return [float(t) for t in np.linspace(times[0], times[-1], n)]


def _split(points_list, mask):
    """The character's meshes (``mask`` True) and the others, of one list of points."""
    chars = [p for p, keep in zip(points_list, mask) if keep]
    others = [p for p, keep in zip(points_list, mask) if not keep]
    return chars, others


class _Tiles:
    """Draws the tiles of one preview with one renderer, counting them and the time spent drawing.

    Parameters
    ----------
    scene : PreviewScene
    size : tuple (width, height)
        Tile size in pixels.
    background : tuple of 3 float
    margin : float
        Free border around the character, as a fraction of its framed size.
    """

    def __init__(self, scene: PreviewScene, size, background, margin: float):
        self.scene = scene
        self.size = size
        self.margin = margin
        self.renderer = Renderer(size, background=background)
        self.mask = scene.character_mask()
        self.front = view_matrix(scene.world_to_front, REST_VIEWS[0][1])
        self.count = 0
        self.seconds = 0.0

    def draw(self, points, camera) -> np.ndarray:
        """One tile (H, W, 3) of the scene at world ``points`` (one (n_i, 3) array per mesh)."""
        t0 = _time.perf_counter()
        img = self.renderer.render(self.scene, points, camera)
        self.seconds += _time.perf_counter() - t0
        self.count += 1
        return img

    def rest_row(self, rest) -> list:
        """The rest pose from each of :data:`REST_VIEWS`, at one scale for all of them.

        The side and back views show the character alone: a backdrop card would hide it from behind.
        """
        chars, others = _split(rest, self.mask)
        views = [view_matrix(self.scene.world_to_front, yaw) for _, yaw in REST_VIEWS]
        exts = np.array([np.diff(Camera.bounds(chars, v), axis=0)[0, :2] for v in views])
        shared = exts.max(axis=0)
        alone = [p if keep else np.zeros((0, 3)) for p, keep in zip(rest, self.mask)]
        row = []
        for v, (_, yaw) in zip(views, REST_VIEWS):
            depth = others if yaw == 0 else None
            cam = Camera.fit(chars, v, self.size, self.margin, extent=shared, depth_points=depth)
            row.append(self.draw(rest if yaw == 0 else alone, cam))
        return row

    def motion_row(self, motion, times, desc: str | None = None, yaw: float = 0.0) -> list:
        """Frames of ``motion`` at ``times`` seen from ``yaw`` degrees (0: the front); ``desc`` labels a
        progress bar."""
        posed = self.scene.points_at(times, motion)
        view = self.front if yaw == 0.0 else view_matrix(self.scene.world_to_front, yaw)
        pairs = list(zip(posed, frame_cameras(posed, self.mask, view, self.size, self.margin)))
        if desc is not None:
            pairs = progress(pairs, desc=desc, unit="frame")
        return [self.draw(p, c) for p, c in pairs]

    def turntable(self, rest, n: int = TURNTABLE_FRAMES, alone: bool = False) -> list:
        """The rest pose turning once about the up axis in ``n`` views (yaw ``360 k / n`` degrees), at
        one scale (the character's radius); ``alone``: views other than the front leave out the
        meshes that do not frame the camera (a backdrop card would hide the character from behind)."""
        chars, others = _split(rest, self.mask)
        self.scene.select_motion(None)
        box = np.diff(Camera.bounds(chars, self.front), axis=0)[0]
        radius = max(float(np.linalg.norm(box[[0, 2]])), 1e-9)
        height = float(box[1])
        without = [p if keep else np.zeros((0, 3)) for p, keep in zip(rest, self.mask)]
        tiles = []
        for yaw in turntable_yaws(n):
            v = view_matrix(self.scene.world_to_front, yaw)
            cam = Camera.fit(chars, v, self.size, self.margin, extent=(radius, height), depth_points=others)
            tiles.append(self.draw(without if alone and yaw != 0.0 else rest, cam))
        return tiles


def turntable_yaws(n: int) -> list:
    """Yaws in degrees of ``n`` views evenly spaced around the character, the front first."""
    return [float(a) for a in np.arange(int(n)) * (360.0 / int(n))]


def _compose_sheet(rows, size, gap: int) -> np.ndarray:
    """Tiles (rows of (H, W, 3) images) laid out on a sheet with ``gap`` pixels between them."""
    cols = max(len(r) for r in rows)
    w, h = size
    sheet = np.empty((len(rows) * h + (len(rows) + 1) * gap, cols * w + (cols + 1) * gap, 3), np.float32)
    sheet[:] = SHEET_COLOUR
    for r, row in enumerate(rows):
        for c, tile in enumerate(row):
            y, x = gap + r * (h + gap), gap + c * (w + gap)
            sheet[y : y + h, x : x + w] = tile
    return sheet


def _gif_motion(scene: PreviewScene, name):
    """The motion named ``name`` (default the first; None when the stage has none)."""
    if name is None:
        return scene.motions[0] if scene.motions else None
    found = [m for m in scene.motions if m.name == name]
    if not found:
        names = ", ".join(m.name for m in scene.motions) or "none"
        raise PreviewError(f"{scene.path}: no motion named '{name}' (motions: {names})")
    return found[0]


def _write_gif(tiles: _Tiles, gif: Path, rest, name, max_fps: float, max_frames: int):
    """Write the GIF of motion ``name`` (a turntable of ``rest`` without motion).

    Returns
    -------
    frames : int
    fps : float
    motion : str or None
        The name of the motion drawn (None for the turntable).
    """
    scene = tiles.scene
    motion = _gif_motion(scene, name)
    if motion is not None:
        times, fps = gif_times(motion.times, scene.time_codes_per_second, max_fps, max_frames)
        images = tiles.motion_row(motion, times, desc="GIF frames")
    else:
        images, fps = tiles.turntable(rest), TURNTABLE_FPS
    write_gif(gif, images, fps)
    return len(images), fps, motion.name if motion is not None else None


def _check_views(motion_views, turntable) -> dict:
    """The yaw of each of :data:`REST_VIEWS` by name, once ``motion_views`` and ``turntable`` are
    known to be valid (else PreviewError naming what is wrong)."""
    yaws = dict(REST_VIEWS)
    unknown = [v for v in motion_views if v not in yaws]
    if unknown or not motion_views:
        raise PreviewError(
            f"motion views must be among {', '.join(yaws)}, got {', '.join(motion_views) or 'none'}"
        )
    if not 0 <= int(turntable) <= 72:
        raise PreviewError(f"--turntable N must be between 0 and 72 views (got {turntable})")
    return yaws


def render_preview(
    stage,
    output,
    *,
    frames=4,
    gif=None,
    size=DEFAULT_SIZE,
    gif_motion=None,
    max_gif_fps: float = 25.0,
    max_gif_frames: int = 120,
    background=BACKGROUND,
    margin: float = 0.06,
    gap: int = 4,
    motion_views=("front",),
    turntable: int = 0,
) -> PreviewResult:
    """Render a contact sheet of a character (and optionally an animated GIF of one motion).

    The sheet's first row is the rest (bind) pose from the front, side (+90 degrees) and back (one
    scale for the three); then, with ``turntable``, a row of views all around it; each further row is one motion seen from the front (and the other
    ``motion_views``) at ``frames`` time codes. The GIF plays a motion (``gif_motion``, default the first) from the front at its sampled
    time codes (at most ``max_gif_fps`` and ``max_gif_frames``); a stage without motion gets a
    turntable of the rest pose (:data:`TURNTABLE_FRAMES` frames).

    Parameters
    ----------
    stage : str, os.PathLike or pxr.Usd.Stage
    output : str or os.PathLike
        The contact sheet (PNG; any format OpenImageIO writes by extension), written atomically.
    frames : int or sequence of float
        Frames per motion, evenly spaced over its time samples, or explicit time codes.
    gif : str or os.PathLike, optional
    size : tuple (width, height)
        Tile size in pixels.
    gif_motion : str, optional
        Name of the motion of the GIF.
    max_gif_fps : float
    max_gif_frames : int
    background : tuple of 3 float
    margin : float
        Free border around the character, as a fraction of its framed size.
    gap : int
        Pixels between tiles.
    motion_views : sequence of str
        Views of each motion's frames, names of :data:`REST_VIEWS` (``front``, ``side``, ``back``):
        one row per motion and view.
    turntable : int
        When > 0, a row of that many views of the rest pose around the character (see
        :func:`turntable_yaws`), after the rest row; at most 72.

    Returns
    -------
    PreviewResult

    Raises
    ------
    StageReadError
        The stage cannot be opened.
    ImageError
        An output cannot be written (folder missing or unwritable, a folder given as file).
    PreviewError
        No headless OpenGL, nothing to draw, or an unknown ``gif_motion``.
    TemplateError
        Malformed skinning data (the message names the prim).
    """
    from charanim_usd.io.atomic import atomic_group
    from charanim_usd.io.image import write_image
    from charanim_usd.usd.guard import guard_stage_outputs

    t_start = _time.perf_counter()
    output = Path(output)
    check_writable(output)
    if gif is not None:
        gif = Path(gif)
        check_writable(gif)
    guard_stage_outputs([("-o", output), ("--gif", gif)], stages=[stage])
    size = (int(size[0]), int(size[1]))
    yaws = _check_views(motion_views, turntable)
    scene = open_scene(stage)
    tiles = _Tiles(scene, size, background, margin)

    scene.select_motion(None)
    rest = scene.rest_points()
    rows, labels = [tiles.rest_row(rest)], [("rest", [name for name, _ in REST_VIEWS])]
    if turntable:
        rows.append(tiles.turntable(rest, int(turntable), alone=True))
        labels.append(("turntable", [f"{yaw:g} deg" for yaw in turntable_yaws(int(turntable))]))
    for motion in scene.motions:
        times = _even_times(motion.times, frames) if isinstance(frames, int) else [float(t) for t in frames]
        for view in motion_views:
            rows.append(tiles.motion_row(motion, times, yaw=yaws[view]))
            labels.append((motion.name if view == "front" else f"{motion.name} ({view})", times))
    sheet = _compose_sheet(rows, size, gap)

    gif_frames, gif_fps, gif_name = 0, 0.0, None
    with atomic_group():  # both files new, or neither (a full disk at the second one)
        if gif is not None:
            gif_frames, gif_fps, gif_name = _write_gif(
                tiles, gif, rest, gif_motion, max_gif_fps, max_gif_frames
            )
        write_image(output, sheet, attributes={"png:compressionLevel": 6})
    scene.select_motion(None)
    tiles.renderer.release()
    return PreviewResult(
        png=output,
        gif=gif,
        rows=labels,
        tile_size=size,
        sheet_size=(sheet.shape[1], sheet.shape[0]),
        gif_frames=gif_frames,
        gif_fps=gif_fps,
        gif_motion=gif_name,
        tiles_rendered=tiles.count,
        render_seconds=tiles.seconds,
        total_seconds=_time.perf_counter() - t_start,
        renderer=tiles.renderer.info,
    )


def shell_views(stage, size=(600, 700), yaws=(0.0, 180.0), margin: float = 0.05) -> dict:
    """The character at rest, unlit, with and without its outline shells, from each yaw: what
    :func:`charanim_usd.checks.views.outline_line` measures.

    Parameters
    ----------
    stage : path-like or pxr.Usd.Stage
    size : (width, height)
    yaws : sequence of float
        Degrees about the up axis (0: the drawing's view).
    margin : float

    Returns
    -------
    dict
        yaw -> ``(with_shell, without_shell)``, (H, W, 3) float32 each, on :data:`BACKGROUND`;
        the skinned meshes only (no backdrop card).
    """
    import copy

    from charanim_usd.usd.outline import SHELL_SUFFIX

    scene = open_scene(stage)
    rest = scene.rest_points()
    keep = [i for i, m in enumerate(scene.meshes) if m.skinned]
    body = [i for i in keep if not scene.meshes[i].path.endswith(SHELL_SUFFIX)]
    renderer = Renderer(size, ambient=1.0, samples=0)
    out = {}
    try:
        for yaw in yaws:
            cam = Camera.fit(
                [rest[i] for i in keep], view_matrix(scene.world_to_front, yaw), size, margin=margin
            )
            pics = []
            for chosen in (keep, body):
                part = copy.copy(scene)
                part.meshes = [scene.meshes[i] for i in chosen]
                pics.append(renderer.render(part, [rest[i] for i in chosen], cam))
            out[float(yaw)] = tuple(pics)
    finally:
        renderer.release()
    return out
