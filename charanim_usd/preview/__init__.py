"""Preview pictures of a character stage, rendered headless: a contact sheet (PNG) and an animated GIF.

- :mod:`~charanim_usd.preview.scene`: what is drawn (meshes, looks, posed points over time);
- :mod:`~charanim_usd.preview.camera`: view directions and framing;
- :mod:`~charanim_usd.preview.gl`: the OpenGL renderer (moderngl on EGL);
- :mod:`~charanim_usd.preview.gif`: animated GIF writing;
- :mod:`~charanim_usd.preview.sheet`: the contact sheet, :func:`render_preview`.
"""

from charanim_usd.errors import PreviewError
from charanim_usd.preview.camera import Camera, frame_cameras, view_matrix
from charanim_usd.preview.gif import gif_times, write_gif
from charanim_usd.preview.gl import BACKGROUND, DEFAULT_SIZE, Renderer, renderer_status
from charanim_usd.preview.scene import (
    NEUTRAL_GREY,
    Look,
    MeshPart,
    Motion,
    PreviewMesh,
    PreviewScene,
    open_scene,
)
from charanim_usd.preview.sheet import PreviewResult, parse_frames, parse_size, render_preview

__all__ = [
    "BACKGROUND",
    "DEFAULT_SIZE",
    "NEUTRAL_GREY",
    "Camera",
    "Look",
    "MeshPart",
    "Motion",
    "PreviewError",
    "PreviewMesh",
    "PreviewResult",
    "PreviewScene",
    "Renderer",
    "frame_cameras",
    "gif_times",
    "open_scene",
    "parse_frames",
    "parse_size",
    "render_preview",
    "renderer_status",
    "view_matrix",
    "write_gif",
]
