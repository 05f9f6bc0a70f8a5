"""What a preview draws: the visible meshes of a stage, their looks, and their points over time.

A stage with Skeletons and no visible mesh (``charanim bvh2usd`` output) is drawn as its bones
(:mod:`charanim_usd.preview.skeleton`), posed by the same skinning as a mesh.

- every visible Mesh (purpose default or render, and an outline shell of purpose proxy,
  :mod:`charanim_usd.usd.outline`, as usdview shows it); a mesh UsdSkel skins is posed by
  :func:`charanim_usd.usd.skinning.read_skinning` + :class:`charanim_usd.anim.lbs.LinearBlendSkinner`
  (UsdSkel's linear blend skinning in numpy) and taken to world space by its skeleton's
  local-to-world transform; any other mesh (a backdrop card, a prop) by its own local-to-world
  transform;
- its look: the material bound for the ``preview`` purpose (GeomSubsets of the ``materialBind``
  family included), a UsdPreviewSurface whose ``diffuseColor`` is a UsdUVTexture (``inputs:file``,
  resolved by Ar, also inside a ``.usdz`` package; ``scale``/``bias``; ``wrapS``/``wrapT``) read by
  the primvar its UsdPrimvarReader_float2 names, or a constant ``diffuseColor``; else
  ``primvars:displayColor``; else neutral grey. Primvars of any interpolation, indexed or not.
  Its ``emissiveColor`` (texture or constant, read the same way) is added unlit to the lit
  diffuse colour, as UsdPreviewSurface defines it: a backdrop card whose photo drives the emission
  over a black diffuse shows the photo; an emitter with no authored diffuse shows its emission alone.

"Rest" is the bind pose (``points @ geomBindTransform`` in skeleton space, the shape the fit works
on). Motions are the variants of a ``motion`` variant set on a SkelRoot (or one of its ancestors),
selected in the stage's session layer (the input is never modified); without one, the stage's bound
animation over its time samples. The front is the direction the character faces
(:func:`charanim_usd.usd.template.read_template`'s ``front``; for a Y-up stage +Z by default).
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from charanim_usd.core.geometry import transform_points, triangulate
from charanim_usd.errors import CharanimError, ImageError, PreviewError, TemplateError
from charanim_usd.usd.variants import VARIANT_SET

log = logging.getLogger(__name__)

__all__ = ["NEUTRAL_GREY", "Look", "MeshPart", "Motion", "PreviewMesh", "PreviewScene", "open_scene"]

#: Colour of a mesh with no material, texture or displayColor.
NEUTRAL_GREY = (0.62, 0.62, 0.62)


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
    emissive : Look or None
        The surface's ``emissiveColor`` when it is authored and not black: its texture (and st,
        scale, bias, wrap) or constant ``colour``; drawn unlit, added to the lit diffuse colour.
    """

    texture: str | None = None
    st_name: str | None = None
    scale: tuple = (1.0, 1.0, 1.0)
    bias: tuple = (0.0, 0.0, 0.0)
    repeat: tuple = (True, True)
    colour: tuple | None = None
    material: str | None = None
    emissive: Look | None = None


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
    emissive_st : ndarray of float32, shape (m, 3, 2), or None
        Texture coordinates of the look's emissive texture at the corners.
    """

    triangles: np.ndarray
    st: np.ndarray | None
    colour: np.ndarray
    look: Look
    emissive_st: np.ndarray | None = None


@dataclass
class PreviewMesh:
    """One Mesh prim to draw: how its points are posed and how it is coloured.

    Attributes
    ----------
    path : str
    parts : list of MeshPart
    skinned : bool
        Posed by a skeleton (else by its own transform).
    cull : bool
        Back faces are not drawn: the mesh authors ``doubleSided = false`` (an outline shell); a
        mesh that leaves ``doubleSided`` unauthored is drawn from both sides, leniently.
    flip : bool
        Its front faces are clockwise in world space (``orientation = leftHanded`` or a mirroring
        transform, not both).
    """

    path: str
    parts: list
    skinned: bool
    cull: bool = False
    flip: bool = False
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
        Nothing to draw (no visible mesh with faces and no skeleton with a bone).
    """

    def __init__(self, stage):
        from charanim_usd.usd.stage import as_stage

        self.stage, self.path = as_stage(stage)
        self.textures: dict = {}
        self._missing_textures: set = set()
        self.time_codes_per_second = float(self.stage.GetTimeCodesPerSecond() or 24.0)
        self._motion_prim = self._find_motion_prim()
        self._initial_variant = None
        if self._motion_prim is not None:
            vset = self._motion_prim.GetVariantSets().GetVariantSet(VARIANT_SET)
            self._initial_variant = vset.GetVariantSelection() or None
        self._load()
        self.world_to_front = self._front()
        self.motions = self._list_motions()

    # ---- loading

    def _traverse(self):
        """The stage's prims, instance proxies included."""
        from pxr import Usd

        return self.stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))

    def _find_motion_prim(self):
        """The SkelRoot, or the nearest of its ancestors, that has the motion variant set (or None)."""
        from pxr import UsdSkel

        roots = [p for p in self._traverse() if p.IsA(UsdSkel.Root)]
        for root in roots:
            prim = root
            while prim and not prim.IsPseudoRoot():
                if prim.GetVariantSets().HasVariantSet(VARIANT_SET):
                    return prim
                prim = prim.GetParent()
        return None

    def _load(self):
        """Read the meshes to draw (and the skinning) under the current variant selection."""
        from pxr import Usd, UsdGeom, UsdSkel

        from charanim_usd.anim.lbs import LinearBlendSkinner
        from charanim_usd.usd.outline import is_outline_shell
        from charanim_usd.usd.skinning import read_skinning

        self._skinning = None
        skinned = {}
        if any(p.IsA(UsdSkel.Root) for p in self._traverse()):
            self._skinning = read_skinning(self.stage)
            for skel in self._skinning.skeletons:
                for m in skel.meshes:
                    skinned[m.path] = (skel, m)
        meshes = []
        earliest = Usd.TimeCode.EarliestTime()
        for prim in self._traverse():
            if not prim.IsA(UsdGeom.Mesh):
                continue
            img = UsdGeom.Imageable(prim)
            if img.ComputeVisibility(earliest) == UsdGeom.Tokens.invisible:
                continue
            purpose = img.ComputePurpose()
            if purpose not in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render) and not (
                purpose == UsdGeom.Tokens.proxy and is_outline_shell(prim)
            ):
                continue
            path = str(prim.GetPath())
            parts = self._read_parts(prim)
            if not parts:
                continue
            sided = UsdGeom.Mesh(prim).GetDoubleSidedAttr()
            cull = bool(sided.HasAuthoredValue() and not sided.Get())
            left = UsdGeom.Mesh(prim).GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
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
                linear = np.asarray(data.geom_bind)[:3, :3] @ np.asarray(skel.skel_to_world)[:3, :3]
            else:
                mesh = PreviewMesh(path, parts, False, _prim=prim)
                linear = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(earliest))[:3, :3]
            mesh.cull = cull
            mesh.flip = left != bool(np.linalg.det(linear) < 0)
            meshes.append(mesh)
        self._bare = not meshes and self._skinning is not None
        if self._bare:
            meshes = [self._bones(skel) for skel in self._skinning.bare_skeletons]
            meshes = [m for m in meshes if m is not None]
        if not meshes:
            raise PreviewError(
                f"{self.path}: nothing to draw (no visible Mesh with faces, no Skeleton with bones)"
            )
        self.meshes = meshes

    def _bones(self, skel):
        """A skeleton with no mesh drawn as sticks (:mod:`charanim_usd.preview.skeleton`), or None."""
        from charanim_usd.anim.lbs import LinearBlendSkinner
        from charanim_usd.preview.skeleton import bone_sticks

        points, tris, idx, colours = bone_sticks(skel.bind_transforms, skel.parents, skel.joint_names)
        if not len(tris):
            return None
        corner = np.repeat(colours[:, None, :], 3, axis=1).astype(np.float32)
        part = MeshPart(tris, None, corner, Look())
        skinner = LinearBlendSkinner(points, idx, np.ones(idx.shape), np.eye(4), skel.bind_transforms)
        return PreviewMesh(f"{skel.path}/bones", [part], True, _skinner=skinner, _skeleton=skel, _rest=points)

    def _read_parts(self, prim):
        from pxr import Usd, UsdGeom, UsdShade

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
        emissive, emissive_st = look.emissive, None
        if emissive is not None and emissive.texture is not None:
            emissive_st = self._corners(prim, emissive.st_name or "st", sel, info)
            if emissive_st is None:
                log.warning(
                    "%s: no usable primvar '%s' for the emissive texture; drawn without it",
                    where,
                    emissive.st_name,
                )
                emissive = None
            else:
                emissive_st = emissive_st[..., :2].astype(np.float32)
        if st is None or emissive is not look.emissive:
            look = Look(
                texture=look.texture if st is not None else None,
                st_name=look.st_name,
                scale=look.scale,
                bias=look.bias,
                repeat=look.repeat,
                colour=look.colour,
                material=look.material,
                emissive=emissive,
            )
        colour = np.ascontiguousarray(colour, dtype=np.float32)
        return MeshPart(triangles[sel], st, colour, look, emissive_st)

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
        diffuse = self._channel(surface, "diffuseColor", where)
        emissive = self._channel(surface, "emissiveColor", where)
        if emissive.texture is None and (emissive.colour is None or not any(emissive.colour)):
            emissive = None
        for name in ("texture", "st_name", "scale", "bias", "repeat", "colour"):
            setattr(look, name, getattr(diffuse, name))
        if emissive is not None:
            look.emissive = emissive
            if look.texture is None and look.colour is None:  # an emitter with no authored diffuse
                look.colour = (0.0, 0.0, 0.0)
        return look

    def _channel(self, surface, name, where) -> Look:
        """Input ``name`` of a UsdPreviewSurface: a UsdUVTexture (texture, st, scale, bias, wrap) or a
        constant colour (``colour``); a Look with neither when it is unauthored or unreadable."""
        out = Look()
        texture = _connected_shader(surface, name)
        if texture is None:
            value = _input_value(surface, name)
            if value is not None:
                out.colour = _vec3(value, NEUTRAL_GREY)
            return out
        if _shader_id(texture) != "UsdUVTexture":
            log.warning(
                "%s: %s comes from a %s shader, not a UsdUVTexture; ignored",
                where,
                name,
                _shader_id(texture) or "unknown",
            )
            return out
        fallback = _input_value(texture, "fallback")
        key = self._texture(_input_value(texture, "file"), texture, where)
        if key is None:
            out.colour = _vec3(fallback, NEUTRAL_GREY) if fallback is not None else None
            return out
        out.texture = key
        reader = _connected_shader(texture, "st")
        varname = _input_value(reader, "varname") if reader is not None else None
        out.st_name = str(varname) if varname else "st"
        out.scale = _vec3(_input_value(texture, "scale"), (1.0, 1.0, 1.0))
        out.bias = _vec3(_input_value(texture, "bias"), (0.0, 0.0, 0.0))
        out.repeat = tuple(
            str(_input_value(texture, w) or "repeat") not in ("clamp", "black") for w in ("wrapS", "wrapT")
        )
        return out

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
            vset = self._motion_prim.GetVariantSets().GetVariantSet(VARIANT_SET)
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
        if not times and self._bare:
            times = sorted(
                {t for s in self._skinning.bare_skeletons if s.animation for t in s.animation.time_samples}
            )
        if len(times) <= 1:
            return []
        return [float(t) for t in times]

    def _select(self, variant):
        from pxr import Usd

        if self._motion_prim is None:
            return
        vset = self._motion_prim.GetVariantSets().GetVariantSet(VARIANT_SET)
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
                out.append(transform_points(m._rest, w))
            else:
                out.append(self._static_points(m, earliest))
        return out

    def _static_points(self, m, tc):
        from pxr import UsdGeom

        pts = np.asarray(UsdGeom.Mesh(m._prim).GetPointsAttr().Get(tc) or [], dtype=np.float64).reshape(-1, 3)
        w = np.array(UsdGeom.Xformable(m._prim).ComputeLocalToWorldTransform(tc))
        return transform_points(pts, w)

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
                    frames[f][i] = transform_points(skinned[f], to_world[f])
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
