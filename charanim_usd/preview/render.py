"""Preview pictures of a character stage: a contact sheet (PNG) and an animated GIF, rendered headless.

The renderer is OpenGL 3.3 through ``moderngl`` on a standalone EGL context: on a machine without a
GPU or a display, Mesa's llvmpipe software rasterizer (Debian ``libegl1``, ``libegl-mesa0``,
``libgl1-mesa-dri``, ``libgbm1``; ``.ci/system-deps.sh`` installs them) draws the triangles, with
depth test, 4x multisampling and mipmapped texture sampling. Nothing is rasterized by hand.

What is drawn (read with pxr, :class:`PreviewScene`):

- every visible Mesh (purpose default or render); a mesh UsdSkel skins is posed by
  :mod:`charanim_usd.usd.skinning` + :class:`charanim_usd.anim.lbs.LinearBlendSkinner` (UsdSkel's
  linear blend skinning in numpy) and taken to world space by its skeleton's local-to-world
  transform; any other mesh (a backdrop card, a prop) by its own local-to-world transform;
- its look: the material bound for the ``preview`` purpose (GeomSubsets of the ``materialBind``
  family included), a UsdPreviewSurface whose ``diffuseColor`` is a UsdUVTexture (``inputs:file``,
  resolved by Ar, also inside a ``.usdz`` package; ``scale``/``bias``; ``wrapS``/``wrapT``) read by
  the primvar its UsdPrimvarReader_float2 names, or a constant ``diffuseColor``; else
  ``primvars:displayColor``; else neutral grey. Primvars of any interpolation, indexed or not;
- lit by a headlight and ambient light (Lambert, two-sided), orthographic camera.

"Rest" is the bind pose (``points @ geomBindTransform`` in skeleton space, the shape the fit works
on). Motions are the variants of a ``motion`` variant set on a SkelRoot (or one of its ancestors),
selected in the stage's session layer (the input is never modified); without one, the stage's bound
animation over its time samples. The front is the direction the character faces
(:func:`charanim_usd.usd.template.read_template`'s ``front``; for a Y-up stage +Z by default).

Public API: :func:`render_preview` (what ``charanim preview`` runs), :func:`open_scene`,
:class:`PreviewScene`, :class:`Camera`, :func:`view_matrix`, :class:`Renderer`,
:func:`write_gif`, :func:`renderer_status`.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from charanim_usd.errors import CharanimError, ImageError, PreviewError, TemplateError
from charanim_usd.progress import progress

log = logging.getLogger("charanim_usd")

__all__ = [
    "PreviewError",
    "Look",
    "MeshPart",
    "PreviewMesh",
    "Motion",
    "PreviewScene",
    "open_scene",
    "view_matrix",
    "Camera",
    "Renderer",
    "renderer_status",
    "write_gif",
    "PreviewResult",
    "render_preview",
    "parse_size",
    "parse_frames",
    "DEFAULT_SIZE",
    "BACKGROUND",
]

#: Default tile size (width, height) in pixels.
DEFAULT_SIZE = (240, 320)
#: Background colour of a tile (linear-free display RGB in [0, 1]).
BACKGROUND = (0.80, 0.82, 0.86)
#: Colour of the gaps between tiles of the contact sheet.
SHEET_COLOUR = (0.30, 0.30, 0.32)
#: Colour of a mesh with no material, texture or displayColor.
NEUTRAL_GREY = (0.62, 0.62, 0.62)
#: Views of the rest pose row: name and yaw about the up axis in degrees.
REST_VIEWS = (("front", 0.0), ("side", 90.0), ("back", 180.0))
#: Debian packages that provide headless EGL + Mesa llvmpipe (see .ci/system-deps.sh).
SYSTEM_PACKAGES = ("libegl1", "libgl1", "libegl-mesa0", "libgl1-mesa-dri", "libgbm1")


# --------------------------------------------------------------------------------------------------
# command-line values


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


# --------------------------------------------------------------------------------------------------
# reading the stage


@dataclass
class Look:
    """How a set of triangles is coloured.

    Attributes
    ----------
    texture : str or None
        Key of the texture in :attr:`PreviewScene.textures` (its resolved path).
    st_name : str or None
        Primvar read for texture coordinates.
    scale, bias : tuple of 3 float
        UsdUVTexture ``scale``/``bias`` (rgb) applied to the texture sample.
    repeat : tuple of 2 bool
        Wrap mode along s and t (False: clamp).
    colour : tuple of 3 float or None
        Constant ``diffuseColor`` of the surface (used when there is no texture).
    material : str or None
        Prim path of the bound material.
    """

    texture: str | None = None
    st_name: str | None = None
    scale: tuple = (1.0, 1.0, 1.0)
    bias: tuple = (0.0, 0.0, 0.0)
    repeat: tuple = (True, True)
    colour: tuple | None = None
    material: str | None = None


@dataclass
class MeshPart:
    """Triangles of a mesh that share a look, with per-corner attributes.

    Attributes
    ----------
    triangles : ndarray of int, shape (m, 3)
        Indices into the mesh's points.
    st : ndarray of float32, shape (m, 3, 2), or None
        Texture coordinates at the corners (when the look has a texture and the primvar exists).
    colour : ndarray of float32, shape (m, 3, 3)
        Base colour at the corners (used where there is no texture).
    look : Look
    """

    triangles: np.ndarray
    st: np.ndarray | None
    colour: np.ndarray
    look: Look


@dataclass
class PreviewMesh:
    """One Mesh prim to draw: how its points are posed and how it is coloured.

    Attributes
    ----------
    path : str
    parts : list of MeshPart
    skinned : bool
        Posed by a skeleton (else by its own transform).
    """

    path: str
    parts: list
    skinned: bool
    _skinner: object = field(default=None, repr=False)
    _skeleton: object = field(default=None, repr=False)
    _rest: np.ndarray | None = field(default=None, repr=False)  # bind-pose points, skeleton space
    _prim: object = field(default=None, repr=False)


@dataclass
class Motion:
    """A motion of the character.

    Attributes
    ----------
    name : str
        The variant name, or ``'animation'`` for the stage's bound animation.
    variant : str or None
        Variant of the ``motion`` variant set (None for the stage's own animation).
    times : list of float
        Sorted time codes at which the motion's joint transforms are sampled.
    """

    name: str
    variant: str | None
    times: list


def _vec3(value, default):
    if value is None:
        return default
    try:
        v = tuple(float(x) for x in value)
    except TypeError:
        v = (float(value),) * 3
    return tuple(v[:3]) if len(v) >= 3 else (v[0],) * 3


def _input_value(shader, name):
    """Value of a shader input, following connections (material interface inputs) to their source."""
    from pxr import UsdShade

    inp = shader.GetInput(name)
    if not inp:
        return None
    attrs = inp.GetValueProducingAttributes()
    for attr in attrs:
        if UsdShade.Input.IsInput(attr) or not UsdShade.Output.IsOutput(attr):
            value = attr.Get()
            if value is not None:
                return value
    return inp.Get()


def _connected_shader(shader, name):
    """The shader whose output feeds input ``name`` of ``shader`` (None when it is a plain value)."""
    from pxr import UsdShade

    inp = shader.GetInput(name)
    if not inp:
        return None
    for attr in inp.GetValueProducingAttributes():
        if UsdShade.Output.IsOutput(attr):
            return UsdShade.Shader(attr.GetPrim())
    return None


def _shader_id(shader) -> str:
    sid = shader.GetIdAttr().Get() if shader else None
    return str(sid or "")


class PreviewScene:
    """The drawable content of a stage, posed at the rest pose or at a time of a motion.

    Parameters
    ----------
    stage : str, os.PathLike or pxr.Usd.Stage
        Opened read-only (a path is opened with :func:`charanim_usd.usd.stage.open_stage`); variant
        selections go into the stage's session layer, never into a file.

    Attributes
    ----------
    path : str
    stage : pxr.Usd.Stage
    meshes : list of PreviewMesh
    textures : dict str -> ndarray (H, W, C) float32
        Texture images by resolved path (C = 1..4, values in [0, 1], row 0 at the top).
    motions : list of Motion
    world_to_front : ndarray, shape (4, 4)
        World space to front view space (x right, y up, z toward the viewer), row-vector.
    time_codes_per_second : float

    Raises
    ------
    StageReadError
        The file cannot be opened as a stage.
    TemplateError
        A skeleton or skinned mesh is malformed, or a mesh's topology is (message names the prim).
    PreviewError
        Nothing to draw (no visible mesh with faces).
    """

    def __init__(self, stage):
        from pxr import Usd

        from charanim_usd.usd.stage import open_stage

        if isinstance(stage, Usd.Stage):
            self.stage = stage
            layer = stage.GetRootLayer()
            self.path = layer.realPath or layer.identifier
        else:
            self.path = os.fspath(stage)
            self.stage = open_stage(stage, "stage")
        self.textures: dict = {}
        self._missing_textures: set = set()
        self.time_codes_per_second = float(self.stage.GetTimeCodesPerSecond() or 24.0)
        self._motion_prim = self._find_motion_prim()
        self._initial_variant = None
        if self._motion_prim is not None:
            vset = self._motion_prim.GetVariantSets().GetVariantSet("motion")
            self._initial_variant = vset.GetVariantSelection() or None
        self._load()
        self.world_to_front = self._front()
        self.motions = self._list_motions()

    # ---- loading

    def _find_motion_prim(self):
        from pxr import Usd, UsdSkel

        predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        roots = [p for p in self.stage.Traverse(predicate) if p.IsA(UsdSkel.Root)]
        for root in roots:
            prim = root
            while prim and not prim.IsPseudoRoot():
                if prim.GetVariantSets().HasVariantSet("motion"):
                    return prim
                prim = prim.GetParent()
        return None

    def _load(self):
        from pxr import Usd, UsdGeom, UsdSkel

        from charanim_usd.anim.lbs import LinearBlendSkinner
        from charanim_usd.usd.skinning import read_skinning

        stage = self.stage
        predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        self._skinning = None
        skinned = {}
        if any(p.IsA(UsdSkel.Root) for p in stage.Traverse(predicate)):
            self._skinning = read_skinning(stage)
            for skel in self._skinning.skeletons:
                for m in skel.meshes:
                    skinned[m.path] = (skel, m)
        meshes = []
        earliest = Usd.TimeCode.EarliestTime()
        for prim in stage.Traverse(predicate):
            if not prim.IsA(UsdGeom.Mesh):
                continue
            img = UsdGeom.Imageable(prim)
            if img.ComputeVisibility(earliest) == UsdGeom.Tokens.invisible:
                continue
            if img.ComputePurpose() not in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render):
                continue
            path = str(prim.GetPath())
            parts = self._read_parts(prim)
            if not parts:
                continue
            if path in skinned:
                skel, data = skinned[path]
                mesh = PreviewMesh(
                    path,
                    parts,
                    True,
                    _skinner=LinearBlendSkinner(
                        data.points,
                        data.joint_indices,
                        data.joint_weights,
                        data.geom_bind,
                        skel.bind_transforms,
                    ),
                    _skeleton=skel,
                    _rest=data.points_bind,
                    _prim=prim,
                )
            else:
                mesh = PreviewMesh(path, parts, False, _prim=prim)
            meshes.append(mesh)
        if not meshes:
            raise PreviewError(f"{self.path}: nothing to draw (no visible Mesh with faces)")
        self.meshes = meshes

    def _read_parts(self, prim):
        from pxr import Usd, UsdGeom, UsdShade

        from charanim_usd.core.geometry import triangulate

        mesh = UsdGeom.Mesh(prim)
        where = f"{self.path}: {prim.GetPath()}"
        earliest = Usd.TimeCode.EarliestTime()
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(earliest) or [], dtype=np.int64)
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(earliest) or [], dtype=np.int64)
        n_points = len(mesh.GetPointsAttr().Get(earliest) or [])
        if counts.size == 0 or n_points == 0:
            return []
        if indices.size and (indices.min() < 0 or indices.max() >= n_points):
            raise TemplateError(f"{where}: faceVertexIndices reach point {indices.max()} of {n_points}")
        keep = counts >= 3  # degenerate polygons are not drawn
        if not keep.all():
            log.warning("%s: %d faces with fewer than 3 vertices are not drawn", where, int((~keep).sum()))
        tri_fv, face_map = triangulate(counts[keep], np.flatnonzero(np.repeat(keep, counts)), where)
        face_map = np.flatnonzero(keep)[face_map]
        triangles = indices[tri_fv]
        info = (counts, tri_fv, face_map, triangles, n_points, where)

        binding = UsdShade.MaterialBindingAPI(prim)
        purpose = UsdShade.Tokens.preview
        assigned = np.full(len(triangles), -1, dtype=np.int64)
        looks = [self._look(binding.ComputeBoundMaterial(purpose)[0], where)]
        subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()
        for subset in subsets:
            faces = np.asarray(subset.GetIndicesAttr().Get(earliest) or [], dtype=np.int64)
            material = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial(purpose)[0]
            looks.append(self._look(material, f"{self.path}: {subset.GetPrim().GetPath()}"))
            assigned[np.isin(face_map, faces)] = len(looks) - 1
        assigned[assigned < 0] = 0
        parts = []
        for k, look in enumerate(looks):
            sel = np.flatnonzero(assigned == k)
            if sel.size:
                parts.append(self._part(prim, look, sel, info))
        return parts

    def _part(self, prim, look, sel, info):
        counts, tri_fv, face_map, triangles, n_points, where = info
        st = None
        if look.texture is not None:
            st = self._corners(prim, look.st_name or "st", sel, info)
            if st is None:
                log.warning(
                    "%s: no usable primvar '%s' for the texture; drawn without it", where, look.st_name
                )
            else:
                st = st[..., :2].astype(np.float32)
        colour = None
        if look.colour is not None:
            colour = np.broadcast_to(np.asarray(look.colour, np.float32), (sel.size, 3, 3))
        else:
            colour = self._corners(prim, "displayColor", sel, info)
            if colour is not None and colour.shape[-1] >= 3:
                colour = colour[..., :3]
            else:
                colour = np.broadcast_to(np.asarray(NEUTRAL_GREY, np.float32), (sel.size, 3, 3))
        if st is None:
            look = Look(colour=look.colour, material=look.material)
        return MeshPart(triangles[sel], st, np.ascontiguousarray(colour, dtype=np.float32), look)

    def _corners(self, prim, name, sel, info):
        """A primvar's values at the corners of triangles ``sel``: (len(sel), 3, D), or None."""
        from pxr import Usd, UsdGeom

        counts, tri_fv, face_map, triangles, n_points, where = info
        pv = UsdGeom.PrimvarsAPI(prim).FindPrimvarWithInheritance(name)
        if not pv or not pv.HasValue():
            return None
        value = pv.ComputeFlattened(Usd.TimeCode.EarliestTime())
        if value is None or len(value) == 0:
            return None
        arr = np.asarray(value, dtype=np.float32)
        arr = arr.reshape(len(arr), -1)
        interp = pv.GetInterpolation()
        if interp == UsdGeom.Tokens.constant:
            return np.broadcast_to(arr[0], (sel.size, 3, arr.shape[1]))
        if interp == UsdGeom.Tokens.uniform:
            need, rows = len(counts), np.repeat(face_map[sel][:, None], 3, axis=1)
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            need, rows = n_points, triangles[sel]
        else:  # faceVarying
            need, rows = int(counts.sum()), tri_fv[sel]
        if len(arr) < need:
            log.warning(
                "%s: primvar '%s' has %d values for %s interpolation (%d needed); ignored",
                where,
                name,
                len(arr),
                interp,
                need,
            )
            return None
        return arr[rows]

    def _look(self, material, where) -> Look:
        if not material:
            return Look()
        look = Look(material=str(material.GetPath()))
        surface = material.ComputeSurfaceSource()[0]
        if not surface or _shader_id(surface) != "UsdPreviewSurface":
            return look
        texture = _connected_shader(surface, "diffuseColor")
        if texture is None:
            value = _input_value(surface, "diffuseColor")
            if value is not None:
                look.colour = _vec3(value, NEUTRAL_GREY)
            return look
        if _shader_id(texture) != "UsdUVTexture":
            log.warning(
                "%s: diffuseColor comes from a %s shader, not a UsdUVTexture; drawn grey",
                where,
                _shader_id(texture) or "unknown",
            )
            return look
        fallback = _input_value(texture, "fallback")
        asset = _input_value(texture, "file")
        key = self._texture(asset, texture, where)
        if key is None:
            look.colour = _vec3(fallback, NEUTRAL_GREY) if fallback is not None else None
            return look
        look.texture = key
        reader = _connected_shader(texture, "st")
        varname = _input_value(reader, "varname") if reader is not None else None
        look.st_name = str(varname) if varname else "st"
        look.scale = _vec3(_input_value(texture, "scale"), (1.0, 1.0, 1.0))
        look.bias = _vec3(_input_value(texture, "bias"), (0.0, 0.0, 0.0))
        look.repeat = tuple(
            str(_input_value(texture, w) or "repeat") not in ("clamp", "black") for w in ("wrapS", "wrapT")
        )
        return look

    def _texture(self, asset, shader, where):
        """Read the image of an asset path (resolved relative to its layer) into the cache; its key."""
        from pxr import Ar

        from charanim_usd.io.image import read_image

        if asset is None:
            return None
        authored = getattr(asset, "path", str(asset))
        resolved = getattr(asset, "resolvedPath", "") or ""
        if not authored:
            return None
        if not resolved:
            if authored not in self._missing_textures:
                log.warning("%s: texture '%s' does not resolve; drawn without it", where, authored)
                self._missing_textures.add(authored)
            return None
        if resolved in self.textures:
            return resolved
        try:
            if "[" in resolved and resolved.endswith("]"):  # inside a package (.usdz)
                blob = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
                data = blob.GetBuffer() if blob else None
                if not data:
                    raise ImageError(f"{resolved}: cannot read the packaged file")
                suffix = Path(resolved[resolved.rfind("[") + 1 : -1]).suffix
                fd, tmp = tempfile.mkstemp(suffix=suffix)
                try:
                    with os.fdopen(fd, "wb") as fh:
                        fh.write(bytes(data))
                    pixels, _ = read_image(tmp)
                finally:
                    os.unlink(tmp)
            else:
                pixels, _ = read_image(resolved)
        except ImageError as exc:
            log.warning("%s: texture '%s' cannot be read (%s); drawn without it", where, authored, exc)
            return None
        self.textures[resolved] = pixels
        return resolved

    def _front(self) -> np.ndarray:
        from pxr import UsdGeom

        from charanim_usd.usd.template import read_template

        try:
            tpl = read_template(self.path)
            return tpl.world_to_front
        except CharanimError:
            pass
        m = np.eye(4)
        if str(UsdGeom.GetStageUpAxis(self.stage)) == "Z":  # Z-up, facing -Y: x, z->y, -y->z
            m[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
        return m

    def _list_motions(self) -> list:
        if self._motion_prim is not None:
            vset = self._motion_prim.GetVariantSets().GetVariantSet("motion")
            motions = []
            for name in vset.GetVariantNames():
                self._select(name)
                motions.append(Motion(name, name, self._animation_times()))
            self._select(self._initial_variant)
            return [m for m in motions if m.times]
        times = self._animation_times()
        return [Motion("animation", None, times)] if times else []

    def _animation_times(self) -> list:
        if self._skinning is None:
            return []
        times = self._skinning.animation_times()
        if len(times) <= 1:
            return []
        return [float(t) for t in times]

    def _select(self, variant):
        from pxr import Usd

        if self._motion_prim is None:
            return
        vset = self._motion_prim.GetVariantSets().GetVariantSet("motion")
        current = vset.GetVariantSelection() or None
        if current == variant:
            return
        with Usd.EditContext(self.stage, self.stage.GetSessionLayer()):
            if variant is None:
                vset.ClearVariantSelection()
            else:
                vset.SetVariantSelection(variant)
        self._load()

    # ---- posing

    def select_motion(self, motion: Motion | None) -> None:
        """Make ``motion`` (its variant) current; None restores the stage's own selection."""
        self._select(motion.variant if motion is not None else self._initial_variant)

    def rest_points(self) -> list:
        """World-space points of every mesh at the rest (bind) pose: list of (n_i, 3) float64."""
        from pxr import Usd

        out = []
        earliest = Usd.TimeCode.EarliestTime()
        for m in self.meshes:
            if m.skinned:
                w = m._skeleton.skel_to_world
                out.append(m._rest @ w[:3, :3] + w[3, :3])
            else:
                out.append(self._static_points(m, earliest))
        return out

    def _static_points(self, m, tc):
        from pxr import UsdGeom

        pts = np.asarray(UsdGeom.Mesh(m._prim).GetPointsAttr().Get(tc) or [], dtype=np.float64).reshape(-1, 3)
        w = np.array(UsdGeom.Xformable(m._prim).ComputeLocalToWorldTransform(tc))
        return pts @ w[:3, :3] + w[3, :3]

    def points_at(self, times, motion: Motion | None = None) -> list:
        """World-space points of every mesh at each time code.

        Parameters
        ----------
        times : sequence of float
        motion : Motion, optional
            Selected first (its variant); by default the current selection.

        Returns
        -------
        list (one per time) of list (one per mesh) of ndarray (n_i, 3) float64
        """
        from pxr import Usd

        if motion is not None:
            self.select_motion(motion)
        times = [float(t) for t in times]
        frames = [[None] * len(self.meshes) for _ in times]
        poses = {}
        for i, m in enumerate(self.meshes):
            if m.skinned:
                skel = m._skeleton
                if id(skel) not in poses:
                    poses[id(skel)] = (skel.skel_transforms(times), skel.skel_to_world_at(times))
                skel_xf, to_world = poses[id(skel)]
                skinned = m._skinner.solve(skel_xf)  # (F, n, 3) skeleton space
                for f in range(len(times)):
                    w = to_world[f]
                    frames[f][i] = skinned[f] @ w[:3, :3] + w[3, :3]
            else:
                for f, t in enumerate(times):
                    frames[f][i] = self._static_points(m, Usd.TimeCode(t))
        return frames

    def character_mask(self) -> list:
        """Which meshes frame the camera: the skinned ones when there are any, else all (list of bool)."""
        skinned = [m.skinned for m in self.meshes]
        return skinned if any(skinned) else [True] * len(self.meshes)


def open_scene(stage) -> PreviewScene:
    """Read a stage for previewing (see :class:`PreviewScene`)."""
    return PreviewScene(stage)


# --------------------------------------------------------------------------------------------------
# camera


def view_matrix(world_to_front, yaw_degrees: float = 0.0) -> np.ndarray:
    """World space to view space (4, 4), row-vector: the front view turned by ``yaw_degrees``.

    The character is rotated about the view's up axis (y) by ``yaw`` counter-clockwise seen from
    above: 0 is the front, 90 the side (the character's front points to screen right), 180 the back.
    """
    a = math.radians(yaw_degrees)
    c, s = math.cos(a), math.sin(a)
    rot = np.eye(4)
    # row-vector rotation about +y: v @ R
    rot[:3, :3] = [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]
    rot[np.abs(rot) < 1e-15] = 0.0
    return np.asarray(world_to_front, dtype=np.float64) @ rot


@dataclass
class Camera:
    """An orthographic camera looking along -z of its view space.

    Attributes
    ----------
    view : ndarray, shape (4, 4)
        World to view space (row-vector).
    window : tuple (xmin, xmax, ymin, ymax)
        View-space rectangle mapped onto the image.
    depth : tuple (zmin, zmax)
        View-space depth range (zmax nearest the viewer); :meth:`Renderer.render` widens it to
        everything it draws, so nothing is clipped in depth.
    size : tuple (width, height) in pixels
    """

    view: np.ndarray
    window: tuple
    depth: tuple
    size: tuple

    @staticmethod
    def bounds(points_list, view) -> np.ndarray:
        """View-space bounds [[xmin, ymin, zmin], [xmax, ymax, zmax]] of points (list of (n, 3))."""
        pts = [np.asarray(p, dtype=np.float64) for p in points_list if len(p)]
        if not pts:
            return np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
        v = np.concatenate(pts) @ view[:3, :3] + view[3, :3]
        return np.array([v.min(axis=0), v.max(axis=0)])

    @classmethod
    def fit(cls, points_list, view, size, margin: float = 0.06, extent=None, depth_points=None) -> Camera:
        """Frame ``points_list`` (world space, list of (n, 3)) with ``margin`` (fraction) on each side.

        ``extent`` (width, height) in view units overrides the framed size (to share a scale across
        tiles); the window keeps the tile's aspect ratio and is centred on the points' bounds.
        ``depth_points`` (list of (n, 3)) widens the depth range (e.g. a backdrop behind).
        """
        w, h = int(size[0]), int(size[1])
        lo, hi = cls.bounds(points_list, view)
        centre = (lo + hi) / 2
        ext = (hi - lo)[:2] if extent is None else np.asarray(extent, dtype=np.float64)
        ext = np.maximum(ext * (1 + 2 * margin), 1e-9)
        aspect = w / h
        width = max(ext[0], ext[1] * aspect)
        height = width / aspect
        window = (
            centre[0] - width / 2,
            centre[0] + width / 2,
            centre[1] - height / 2,
            centre[1] + height / 2,
        )
        if depth_points is not None:
            dlo, dhi = cls.bounds(list(points_list) + list(depth_points), view)
            lo, hi = np.minimum(lo, dlo), np.maximum(hi, dhi)
        pad = max(hi[2] - lo[2], width, height) * 0.05 + 1e-9
        return cls(np.asarray(view, dtype=np.float64), window, (lo[2] - pad, hi[2] + pad), (w, h))

    def project(self, points) -> np.ndarray:
        """Pixel coordinates (n, 2) of world points (n, 3): x to the right, y down, pixel (i, j) spans
        [i, i+1) x [j, j+1) (its centre at i + 0.5, j + 0.5)."""
        v = np.asarray(points, dtype=np.float64) @ self.view[:3, :3] + self.view[3, :3]
        x0, x1, y0, y1 = self.window
        w, h = self.size
        return np.stack([(v[:, 0] - x0) / (x1 - x0) * w, (y1 - v[:, 1]) / (y1 - y0) * h], axis=1)


# --------------------------------------------------------------------------------------------------
# renderer

_VERTEX = """
#version 330
uniform vec4 window;   // xmin, xmax, ymin, ymax
uniform vec2 depth;    // zmin, zmax
in vec3 in_pos;
in vec3 in_nrm;
in vec2 in_st;
in vec3 in_col;
out vec3 v_nrm;
out vec2 v_st;
out vec3 v_col;
void main() {
    float x = 2.0 * (in_pos.x - window.x) / (window.y - window.x) - 1.0;
    float y = 2.0 * (in_pos.y - window.z) / (window.w - window.z) - 1.0;
    float z = 1.0 - 2.0 * (in_pos.z - depth.x) / (depth.y - depth.x);
    gl_Position = vec4(x, y, z, 1.0);
    v_nrm = in_nrm;
    v_st = in_st;
    v_col = in_col;
}
"""

_FRAGMENT = """
#version 330
uniform sampler2D tex;
uniform bool use_tex;
uniform vec3 tex_scale;
uniform vec3 tex_bias;
uniform float ambient;
in vec3 v_nrm;
in vec2 v_st;
in vec3 v_col;
out vec4 f_colour;
void main() {
    vec3 base = v_col;
    if (use_tex) {
        base = texture(tex, vec2(v_st.x, 1.0 - v_st.y)).rgb * tex_scale + tex_bias;
    }
    float len = length(v_nrm);
    float lambert = len > 0.0 ? abs(v_nrm.z) / len : 1.0;   // headlight along the view axis, two-sided
    f_colour = vec4(clamp(base, 0.0, 1.0) * (ambient + (1.0 - ambient) * lambert), 1.0);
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


def vertex_normals(points, triangles) -> np.ndarray:
    """Area-weighted vertex normals (n, 3) (not normalized) of points (n, 3) and triangles (m, 3)."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    fn = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    out = np.zeros_like(p)
    for k in range(3):
        np.add.at(out, t[:, k], fn)
    return out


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
            np.asarray(p, dtype=np.float64).reshape(-1, 3) @ view[:3, :3] + view[3, :3] for p in points_list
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
            all_tris = np.concatenate([p.triangles for p in mesh.parts])
            normals = vertex_normals(pv, all_tris)
            for part in mesh.parts:
                t = part.triangles
                m = len(t)
                data = np.empty((m, 3, 11), dtype=np.float32)
                data[..., 0:3] = pv[t]
                data[..., 3:6] = normals[t]
                data[..., 6:8] = part.st if part.st is not None else 0.0
                data[..., 8:11] = part.colour
                vbo = ctx.buffer(data.tobytes())
                vao = ctx.vertex_array(prog, [(vbo, "3f 3f 2f 3f", "in_pos", "in_nrm", "in_st", "in_col")])
                use_tex = part.st is not None and part.look.texture is not None
                prog["use_tex"].value = use_tex
                if use_tex:
                    self._texture(scene, part.look.texture, part.look.repeat).use(0)
                    prog["tex"].value = 0
                    prog["tex_scale"].value = tuple(float(v) for v in part.look.scale)
                    prog["tex_bias"].value = tuple(float(v) for v in part.look.bias)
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


# --------------------------------------------------------------------------------------------------
# output


def write_gif(path, frames, fps: float) -> Path:
    """Write RGB frames as a looping animated GIF with OpenImageIO, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    frames : sequence of ndarray (H, W, 3) float in [0, 1]
        All of one size.
    fps : float
        Frames per second (GIF stores delays in 1/100 s).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ImageError
        No frames, mixed sizes, or OpenImageIO fails to write (no partial file is left).
    """
    import OpenImageIO as oiio

    path = Path(path)
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ImageError(f"{path}: no frames to write")
    h, w = frames[0].shape[:2]
    if any(f.shape[:2] != (h, w) for f in frames):
        raise ImageError(f"{path}: frames of different sizes")
    _check_writable(path)
    num = max(1, int(round(float(fps) * 100)))
    specs = []
    for _ in frames:
        spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
        spec.attribute("FramesPerSecond", oiio.TypeRational, (num, 100))
        spec.attribute("oiio:LoopCount", 0)
        spec.attribute("gif:LoopCount", 0)
        specs.append(spec)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp.gif", dir=folder)
    os.close(fd)
    try:
        out = oiio.ImageOutput.create("gif")
        if out is None or not out.open(tmp, specs):
            raise ImageError(
                f"{path}: cannot write a GIF: {oiio.geterror() or (out.geterror() if out else '')}"
            )
        for i, frame in enumerate(frames):
            if i and not out.open(tmp, specs[i], "AppendSubimage"):
                raise ImageError(f"{path}: cannot append frame {i}: {out.geterror()}")
            pixels = np.ascontiguousarray((np.clip(frame[:, :, :3], 0, 1) * 255 + 0.5).astype(np.uint8))
            if not out.write_image(pixels):
                raise ImageError(f"{path}: cannot write frame {i}: {out.geterror()}")
        out.close()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _check_writable(path: Path) -> None:
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ImageError(f"{path}: is a folder; give a file name for the picture")
    if not folder.is_dir():
        raise ImageError(f"{path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ImageError(f"{path}: the folder {folder} is not writable")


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


def _frame_cameras(frames, mask, view, size, margin, depth_frames=None):
    """One camera per frame (list of points lists): a fixed window over all frames unless the
    character travels far (union area > 2x the largest frame's), then a window that follows it."""
    chars = [[p for p, keep in zip(f, mask) if keep] for f in frames]
    others = [[p for p, keep in zip(f, mask) if not keep] for f in frames]
    boxes = [Camera.bounds(c, view) for c in chars]
    exts = np.array([(b[1] - b[0])[:2] for b in boxes])
    biggest = exts.max(axis=0)
    union = np.array([np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)])
    uext = (union[1] - union[0])[:2]
    if uext[0] * uext[1] <= 2.0 * max(biggest[0] * biggest[1], 1e-18):
        allpts = [p for c in chars for p in c]
        cam = Camera.fit(allpts, view, size, margin, depth_points=[p for o in others for p in o])
        return [cam] * len(frames)
    return [Camera.fit(c, view, size, margin, extent=biggest, depth_points=o) for c, o in zip(chars, others)]


def _even_times(times, n: int) -> list:
    if n == 1:
        return [float(times[0])]
    return [float(t) for t in np.linspace(times[0], times[-1], n)]


def _gif_times(times, tcps: float, max_fps: float, max_frames: int):
    """Time codes of the GIF: every ``step`` time codes from the first sample to the last (``step``
    a whole number, >= 1, so that the GIF plays at most ``max_fps`` and has at most ``max_frames``
    frames); returns (times, frames per second)."""
    t0, t1 = float(times[0]), float(times[-1])
    span = t1 - t0
    step = max(1, math.ceil(tcps / max_fps), math.ceil((span + 1) / max_frames))
    count = int(math.floor(span / step + 1e-9)) + 1
    return [t0 + k * step for k in range(count)], tcps / step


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
) -> PreviewResult:
    """Render a contact sheet of a character (and optionally an animated GIF of one motion).

    The sheet's first row is the rest (bind) pose from the front, side (+90 degrees) and back (one
    scale for the three); each further row is one motion seen from the front at ``frames`` time
    codes. The GIF plays a motion (``gif_motion``, default the first) from the front at its sampled
    time codes (at most ``max_gif_fps`` and ``max_gif_frames``); a stage without motion gets a
    turntable of the rest pose (24 frames).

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
    background : tuple of 3 float
    margin : float
        Free border around the character, as a fraction of its framed size.
    gap : int
        Pixels between tiles.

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
    from charanim_usd.io.image import write_image

    t_start = _time.perf_counter()
    output = Path(output)
    _check_writable(output)
    if gif is not None:
        gif = Path(gif)
        _check_writable(gif)
    size = (int(size[0]), int(size[1]))
    scene = open_scene(stage)
    renderer = Renderer(size, background=background)
    mask = scene.character_mask()
    render_time = 0.0
    n_tiles = 0

    def draw(points, cam):
        nonlocal render_time, n_tiles
        t0 = _time.perf_counter()
        img = renderer.render(scene, points, cam)
        render_time += _time.perf_counter() - t0
        n_tiles += 1
        return img

    rows, labels = [], []
    scene.select_motion(None)
    rest = scene.rest_points()
    views = [view_matrix(scene.world_to_front, yaw) for _, yaw in REST_VIEWS]
    chars = [p for p, keep in zip(rest, mask) if keep]
    others = [p for p, keep in zip(rest, mask) if not keep]
    exts = np.array([np.diff(Camera.bounds(chars, v), axis=0)[0, :2] for v in views])
    shared = exts.max(axis=0)
    # the side and back views show the character alone: a backdrop card would hide it from behind
    alone = [p if keep else np.zeros((0, 3)) for p, keep in zip(rest, mask)]
    rows.append(
        [
            draw(
                rest if yaw == 0 else alone,
                Camera.fit(chars, v, size, margin, extent=shared, depth_points=others if yaw == 0 else None),
            )
            for v, (_, yaw) in zip(views, REST_VIEWS)
        ]
    )
    labels.append(("rest", [name for name, _ in REST_VIEWS]))

    front = views[0]
    for motion in scene.motions:
        times = _even_times(motion.times, frames) if isinstance(frames, int) else [float(t) for t in frames]
        posed = scene.points_at(times, motion)
        cams = _frame_cameras(posed, mask, front, size, margin)
        rows.append([draw(p, c) for p, c in zip(posed, cams)])
        labels.append((motion.name, times))

    cols = max(len(r) for r in rows)
    w, h = size
    sheet = np.empty((len(rows) * h + (len(rows) + 1) * gap, cols * w + (cols + 1) * gap, 3), np.float32)
    sheet[:] = SHEET_COLOUR
    for r, row in enumerate(rows):
        for c, tile in enumerate(row):
            y, x = gap + r * (h + gap), gap + c * (w + gap)
            sheet[y : y + h, x : x + w] = tile
    write_image(output, sheet, attributes={"png:compressionLevel": 6})

    gif_frames, gif_fps, gif_name = 0, 0.0, None
    if gif is not None:
        motion = None
        if gif_motion is not None:
            found = [m for m in scene.motions if m.name == gif_motion]
            if not found:
                names = ", ".join(m.name for m in scene.motions) or "none"
                raise PreviewError(f"{scene.path}: no motion named '{gif_motion}' (motions: {names})")
            motion = found[0]
        elif scene.motions:
            motion = scene.motions[0]
        if motion is not None:
            times, gif_fps = _gif_times(
                motion.times, scene.time_codes_per_second, max_gif_fps, max_gif_frames
            )
            posed = scene.points_at(times, motion)
            cams = _frame_cameras(posed, mask, front, size, margin)
            images = [
                draw(p, c) for p, c in progress(list(zip(posed, cams)), desc="GIF frames", unit="frame")
            ]
            gif_name = motion.name
        else:
            scene.select_motion(None)
            turn = [view_matrix(scene.world_to_front, a) for a in np.arange(24) * 15.0]
            radius = max(float(np.linalg.norm(np.diff(Camera.bounds(chars, front), axis=0)[0, [0, 2]])), 1e-9)
            height = float(np.diff(Camera.bounds(chars, front), axis=0)[0, 1])
            images = [
                draw(rest, Camera.fit(chars, v, size, margin, extent=(radius, height), depth_points=others))
                for v in turn
            ]
            gif_fps = 12.0
        write_gif(gif, images, gif_fps)
        gif_frames = len(images)
    scene.select_motion(None)
    renderer.release()
    return PreviewResult(
        png=output,
        gif=gif,
        rows=labels,
        tile_size=size,
        sheet_size=(sheet.shape[1], sheet.shape[0]),
        gif_frames=gif_frames,
        gif_fps=gif_fps,
        gif_motion=gif_name,
        tiles_rendered=n_tiles,
        render_seconds=render_time,
        total_seconds=_time.perf_counter() - t_start,
        renderer=renderer.info,
    )
