"""The preview's renderer: OpenGL 3.3 through ``moderngl`` on a standalone EGL context, headless.

On a machine without a GPU or a display, Mesa's llvmpipe software rasterizer (Debian ``libegl1``,
``libegl-mesa0``, ``libgl1-mesa-dri``, ``libgbm1``; ``.ci/system-deps.sh`` installs them) draws the
triangles, with depth test, 4x multisampling and mipmapped texture sampling. Nothing is rasterized
by hand. Meshes are lit by a headlight and ambient light (Lambert, two-sided), orthographic camera;
a surface's emissive colour (texture or constant) is added unlit. A mesh that authors
``doubleSided = false`` is drawn with back-face culling (an inverted-hull outline shell then shows
as the silhouette line, as in Storm).
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.geometry import transform_points, vertex_normals
from charanim_usd.errors import PreviewError
from charanim_usd.preview.camera import Camera
from charanim_usd.preview.scene import PreviewScene

__all__ = ["BACKGROUND", "DEFAULT_SIZE", "SYSTEM_PACKAGES", "Renderer", "renderer_status"]

#: Default tile size (width, height) in pixels.
DEFAULT_SIZE = (240, 320)
#: Background colour of a tile (display RGB in [0, 1]).
BACKGROUND = (0.80, 0.82, 0.86)
#: Debian packages that provide headless EGL + Mesa llvmpipe (see .ci/system-deps.sh).
SYSTEM_PACKAGES = ("libegl1", "libgl1", "libegl-mesa0", "libgl1-mesa-dri", "libgbm1")

_VERTEX = """
#version 330
uniform vec4 window;   // xmin, xmax, ymin, ymax
uniform vec2 depth;    // zmin, zmax
in vec3 in_pos;
in vec3 in_nrm;
in vec2 in_st;
in vec3 in_col;
in vec2 in_est;
out vec3 v_nrm;
out vec2 v_st;
out vec3 v_col;
out vec2 v_est;
void main() {
    float x = 2.0 * (in_pos.x - window.x) / (window.y - window.x) - 1.0;
    float y = 2.0 * (in_pos.y - window.z) / (window.w - window.z) - 1.0;
    float z = 1.0 - 2.0 * (in_pos.z - depth.x) / (depth.y - depth.x);
    gl_Position = vec4(x, y, z, 1.0);
    v_nrm = in_nrm;
    v_st = in_st;
    v_col = in_col;
    v_est = in_est;
}
"""

_FRAGMENT = """
#version 330
uniform sampler2D tex;
uniform bool use_tex;
uniform vec3 tex_scale;
uniform vec3 tex_bias;
uniform float ambient;
uniform sampler2D emit_tex;
uniform bool use_emit_tex;
uniform vec3 emit_scale;
uniform vec3 emit_bias;
uniform vec3 emit_colour;
in vec3 v_nrm;
in vec2 v_st;
in vec3 v_col;
in vec2 v_est;
out vec4 f_colour;
void main() {
    vec3 base = v_col;
    if (use_tex) {
        base = texture(tex, vec2(v_st.x, 1.0 - v_st.y)).rgb * tex_scale + tex_bias;
    }
    float len = length(v_nrm);
    float lambert = len > 0.0 ? abs(v_nrm.z) / len : 1.0;   // headlight along the view axis, two-sided
    vec3 emit = emit_colour;   // UsdPreviewSurface emissiveColor: added, unlit
    if (use_emit_tex) {
        emit = texture(emit_tex, vec2(v_est.x, 1.0 - v_est.y)).rgb * emit_scale + emit_bias;
    }
    vec3 lit = clamp(base, 0.0, 1.0) * (ambient + (1.0 - ambient) * lambert);
    f_colour = vec4(clamp(lit + max(emit, 0.0), 0.0, 1.0), 1.0);
}
"""

_CONTEXT = None


def _context():
    """The process's one headless OpenGL context (EGL), created on first use."""
    global _CONTEXT
    if _CONTEXT is None:
        try:
            import moderngl
        except ImportError as exc:
            raise PreviewError(
                f"the renderer needs the Python package moderngl ({exc}); pip install moderngl"
            ) from None
        try:
            _CONTEXT = moderngl.create_standalone_context(
                require=330, backend="egl", libgl="libGL.so.1", libegl="libEGL.so.1"
            )
        except Exception as exc:  # glcontext raises plain Exceptions with the EGL reason
            raise PreviewError(
                f"cannot create a headless OpenGL context (EGL, Mesa llvmpipe): {' '.join(str(exc).split())}; "
                f"install the Debian packages {' '.join(SYSTEM_PACKAGES)} (.ci/system-deps.sh)"
            ) from None
    return _CONTEXT


def renderer_status() -> str | None:
    """None when the headless renderer works here, else why not (one line)."""
    try:
        _context()
    except PreviewError as exc:
        return str(exc)
    return None


class Renderer:
    """Draws a :class:`PreviewScene` posed with given points into an RGB image, headless.

    Parameters
    ----------
    size : tuple (width, height)
        Image size in pixels.
    background : tuple of 3 float
        Clear colour (RGB in [0, 1]).
    ambient : float
        Ambient share of the lighting in [0, 1]; the rest is a Lambert headlight (1 gives flat,
        unlit base colours).
    samples : int
        Multisampling (0 or 1: none; clamped to what the driver supports).

    Raises
    ------
    PreviewError
        No headless OpenGL context can be created (system libraries missing).
    """

    def __init__(self, size=DEFAULT_SIZE, background=BACKGROUND, ambient: float = 0.35, samples: int = 4):
        ctx = _context()
        self.ctx = ctx
        self.size = (int(size[0]), int(size[1]))
        self.background = tuple(float(c) for c in background)
        self.ambient = float(ambient)
        self.samples = min(int(samples), int(ctx.max_samples)) if samples and samples > 1 else 0
        self.program = ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self.target = ctx.framebuffer(color_attachments=[ctx.renderbuffer(self.size, 4)])
        if self.samples:
            self.fbo = ctx.framebuffer(
                color_attachments=[ctx.renderbuffer(self.size, 4, samples=self.samples)],
                depth_attachment=ctx.depth_renderbuffer(self.size, samples=self.samples),
            )
        else:
            self.fbo = ctx.framebuffer(
                color_attachments=[ctx.renderbuffer(self.size, 4)],
                depth_attachment=ctx.depth_renderbuffer(self.size),
            )
        self._textures = {}

    @property
    def info(self) -> str:
        """The OpenGL renderer string (e.g. ``llvmpipe (LLVM 15.0.6, 256 bits)``)."""
        return f"{self.ctx.info['GL_RENDERER']} / {self.ctx.info['GL_VERSION']}"

    def _texture(self, scene, key, repeat):
        import moderngl

        tex = self._textures.get(key)
        if tex is None:
            img = scene.textures[key]
            if img.shape[2] == 1:
                img = np.repeat(img, 3, axis=2)
            elif img.shape[2] == 2:
                img = np.repeat(img[:, :, :1], 3, axis=2)
            rgb = np.ascontiguousarray((img[:, :, :3] * 255.0 + 0.5).astype(np.uint8))
            h, w = rgb.shape[:2]
            tex = self.ctx.texture((w, h), 3, rgb.tobytes(), alignment=1)
            tex.build_mipmaps()
            tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            self._textures[key] = tex
        tex.repeat_x, tex.repeat_y = bool(repeat[0]), bool(repeat[1])
        return tex

    def _emission(self, scene, part) -> None:
        """Set the emissive uniforms of one part (texture on unit 1, or a constant; black: none)."""
        prog = self.program
        emit = part.look.emissive
        use = emit is not None and emit.texture is not None and part.emissive_st is not None
        prog["use_emit_tex"].value = use
        colour = emit.colour if emit is not None and emit.colour is not None and not use else (0.0, 0.0, 0.0)
        prog["emit_colour"].value = tuple(float(v) for v in colour)
        if use:
            self._texture(scene, emit.texture, emit.repeat).use(1)
            prog["emit_tex"].value = 1
            prog["emit_scale"].value = tuple(float(v) for v in emit.scale)
            prog["emit_bias"].value = tuple(float(v) for v in emit.bias)

    def render(self, scene: PreviewScene, points_list, camera: Camera) -> np.ndarray:
        """Render the scene's meshes at the given world points.

        Parameters
        ----------
        scene : PreviewScene
        points_list : list of ndarray (n_i, 3)
            World-space points of each of ``scene.meshes`` (from :meth:`PreviewScene.rest_points`
            or :meth:`PreviewScene.points_at`).
        camera : Camera
            Its size must be the renderer's.

        Returns
        -------
        ndarray, shape (H, W, 3), float32
            RGB in [0, 1], row 0 at the top.
        """
        import moderngl

        if tuple(camera.size) != self.size:
            raise PreviewError(f"camera size {camera.size} differs from the renderer's {self.size}")
        ctx = self.ctx
        self.fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        self.fbo.clear(*self.background, 1.0, depth=1.0)
        prog = self.program
        prog["window"].value = tuple(float(v) for v in camera.window)
        prog["ambient"].value = self.ambient
        view = camera.view
        in_view = [
            transform_points(np.asarray(p, dtype=np.float64).reshape(-1, 3), view) for p in points_list
        ]
        zs = [v[:, 2] for v in in_view if len(v)]
        zlo, zhi = camera.depth
        if zs:  # everything drawn fits in depth (a backdrop behind the framed character too)
            z = np.concatenate(zs)
            pad = 0.01 * max(float(z.max() - z.min()), zhi - zlo) + 1e-9
            zlo, zhi = min(zlo, float(z.min()) - pad), max(zhi, float(z.max()) + pad)
        prog["depth"].value = (zlo, zhi)
        for mesh, pv in zip(scene.meshes, in_view):
            if not len(pv):  # left out of this view
                continue
            if mesh.cull:  # single-sided: front faces counter-clockwise on screen unless flipped
                ctx.enable(moderngl.CULL_FACE)
                ctx.front_face = "cw" if mesh.flip else "ccw"
                ctx.cull_face = "back"
            else:
                ctx.disable(moderngl.CULL_FACE)
            all_tris = np.concatenate([p.triangles for p in mesh.parts])
            normals = vertex_normals(pv, all_tris, normalize=False)
            for part in mesh.parts:
                t = part.triangles
                m = len(t)
                data = np.empty((m, 3, 13), dtype=np.float32)
                data[..., 0:3] = pv[t]
                data[..., 3:6] = normals[t]
                data[..., 6:8] = part.st if part.st is not None else 0.0
                data[..., 8:11] = part.colour
                data[..., 11:13] = part.emissive_st if part.emissive_st is not None else 0.0
                vbo = ctx.buffer(data.tobytes())
                layout = (vbo, "3f 3f 2f 3f 2f", "in_pos", "in_nrm", "in_st", "in_col", "in_est")
                vao = ctx.vertex_array(prog, [layout])
                use_tex = part.st is not None and part.look.texture is not None
                prog["use_tex"].value = use_tex
                if use_tex:
                    self._texture(scene, part.look.texture, part.look.repeat).use(0)
                    prog["tex"].value = 0
                    prog["tex_scale"].value = tuple(float(v) for v in part.look.scale)
                    prog["tex_bias"].value = tuple(float(v) for v in part.look.bias)
                self._emission(scene, part)
                vao.render(moderngl.TRIANGLES)
                vao.release()
                vbo.release()
        if self.samples:
            ctx.copy_framebuffer(self.target, self.fbo)
            src = self.target
        else:
            src = self.fbo
        raw = src.read(components=3, alignment=1)
        w, h = self.size
        img = np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)[::-1]
        return img.astype(np.float32) / 255.0

    def release(self) -> None:
        """Free the GPU objects (the context stays for the process)."""
        for tex in self._textures.values():
            tex.release()
        self._textures.clear()
        self.fbo.release()
        self.target.release()
        self.program.release()
