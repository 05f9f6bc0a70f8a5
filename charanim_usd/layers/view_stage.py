"""A textured character read off its written stage, for the view-quality measure.

:func:`read_view_stage` gives what :func:`charanim_usd.checks.views.view_quality` measures, read
the way a renderer reads the stage: the character meshes' points posed by UsdSkel
(``SkinningQuery.ComputeSkinnedPoints``, through :class:`charanim_usd.usd.skinning.UsdSkelEvaluator`;
identity skinning transforms give the bind pose), their triangles (outward winding: the sign of the
enclosed volume decides), the ``st`` primvar the bound UsdPreviewSurface's ``diffuseColor`` texture
reads and that texture's pixels, the outline shell's colour and offset (:mod:`charanim_usd.usd.outline`),
and the drawing, its silhouette and pixel-to-stage map from the fit's CharanimContour prim.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from charanim_usd.core.geometry import triangulate
from charanim_usd.errors import TextureError

__all__ = ["ViewStage", "read_view_stage", "extremity_joints"]


@dataclass
class ViewStage:
    """What :func:`read_view_stage` read.

    Attributes
    ----------
    corners : (m, 3, 3) float64
        Every character triangle's corners in front view space, bind pose, outward winding.
    posed : dict
        Time code -> (m, 3, 3) corners posed by UsdSkel at that time.
    corner_st : (m, 3, 2) float64
    texture : (R, S, C) float32
    drawing : (H, W, 3) float32
    mask : (H, W) bool
    pixel_to_stage : (3, 3) float64
    outline_colour : (3,) float64 or None
        The shell material's ``emissiveColor`` encoded as sRGB (None without a shell).
    outline_px : float
        The shell's offset from the mesh where it is least (the 10th percentile of its points'),
        in drawing pixels: half the drawn line's width (the shell stands further out over a
        wrinkled surface's valleys); 0 without a shell.
    time_range : (float, float)
        The stage's start and end time codes.
    extremities : dict
        ``"feet"``, ``"hands"`` -> (m,) bool: triangles all of whose corners are skinned mostly to
        a foot, toe or hand joint or a joint below one (:func:`extremity_joints`).
    drawn : (m, 3, 3) float64 or None
        The corners in the drawing's pose: where a fit posed the template like the drawing (its
        stored ``poseAngles``), the bind pose skinned into those angles
        (:func:`charanim_usd.fit.posing.pose_front`), the pose in which the mesh lies on the drawing;
        None when the fit did not pose (the bind pose lies on it).
    """

    corners: np.ndarray
    posed: dict
    corner_st: np.ndarray
    texture: np.ndarray
    drawing: np.ndarray
    mask: np.ndarray
    pixel_to_stage: np.ndarray
    outline_colour: np.ndarray | None
    outline_px: float
    time_range: tuple = field(default=(0.0, 0.0))
    extremities: dict = field(default_factory=dict)
    drawn: np.ndarray | None = None

    @property
    def on_drawing(self) -> np.ndarray:
        """(m, 3, 3) corners in the pose that lies on the drawing: :attr:`drawn`, else the bind pose."""
        return self.corners if self.drawn is None else self.drawn


def extremity_joints(names, parents, positions) -> dict:
    """``"feet"``, ``"hands"`` -> (J,) bool: the joints with the roles ``l_foot``, ``r_foot``,
    ``l_toe``, ``r_toe`` (``l_hand``, ``r_hand``) and every joint below one
    (:func:`charanim_usd.anim.jointmap.assign_roles`)."""
    from charanim_usd.anim.jointmap import assign_roles

    _, roles, _ = assign_roles(names, parents, positions)
    parents = np.asarray(parents, dtype=np.int64)
    out = {}
    for name, wanted in (("feet", ("foot", "toe")), ("hands", ("hand",))):
        flag = np.array([roles.get(i, "").split("_")[-1] in wanted for i in range(len(names))])
        for j in range(len(names)):  # parents precede children
            if parents[j] >= 0 and flag[parents[j]]:
                flag[j] = True
        out[name] = flag
    return out


def _bound_texture(prim, where):
    """(resolved texture path, st primvar name) of the diffuseColor texture bound to ``prim``."""
    from pxr import UsdShade

    material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    surface = material.ComputeSurfaceSource()[0] if material else None
    if not surface:
        raise TextureError(f"{where}: no bound material with a surface")
    src = surface.GetInput("diffuseColor").GetConnectedSource() if surface.GetInput("diffuseColor") else None
    if not src:
        raise TextureError(f"{where}: diffuseColor is not a texture")
    tex = UsdShade.Shader(src[0].GetPrim())
    path = tex.GetInput("file").Get().resolvedPath
    reader = tex.GetInput("st").GetConnectedSource()
    name = "st"
    if reader:
        attrs = UsdShade.Shader(reader[0].GetPrim()).GetInput("varname").GetValueProducingAttributes()
        if attrs and attrs[0].Get():
            name = str(attrs[0].Get())
    return path, name


def _corner_st(prim, name, tri_fv, triangles, where):
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
    if not pv or not pv.HasValue():
        raise TextureError(f"{where}: no primvar {name}")
    values = np.asarray(pv.ComputeFlattened(), dtype=np.float64)
    interp = pv.GetInterpolation()
    if interp == UsdGeom.Tokens.faceVarying:
        return values[tri_fv]
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return values[triangles]
    raise TextureError(f"{where}: {name} has {interp} interpolation")


def _shell_colour(stage, prim):
    from pxr import UsdShade

    from charanim_usd.texture.strokes import linear_to_srgb

    material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    surface = material.ComputeSurfaceSource()[0]
    return linear_to_srgb(np.asarray(surface.GetInput("emissiveColor").Get(), dtype=np.float64))


def _drawing(stage, tpl, path):
    """The drawing, its silhouette (rebuilt as the fit made it) and the pixel-to-stage map."""
    from charanim_usd.layers.material import read_contour_prim, rebuild_contour
    from charanim_usd.texture.images import rgb

    data = read_contour_prim(stage, tpl.skel_root_path, str(path))
    pixels, _info, contour = rebuild_contour(data)
    return rgb(pixels), np.asarray(contour.mask, dtype=bool), data["pixel_to_stage"]


def read_view_stage(path, times=()) -> ViewStage:
    """Read a textured character's stage (see the module's description).

    Parameters
    ----------
    path : path-like
        A stage written by ``charanim texture`` (or one that sublayers it, with its animation).
    times : sequence of float
        Time codes to pose the character at with UsdSkel (besides the bind pose).

    Returns
    -------
    ViewStage

    Raises
    ------
    TextureError
        A mesh without a bound texture or its ``st``.
    """
    from pxr import Gf, Usd, UsdGeom, Vt

    from charanim_usd.fit.posing import pose_front
    from charanim_usd.io.image import read_image
    from charanim_usd.usd.fit_inputs import stored_pose_angles
    from charanim_usd.usd.outline import SHELL_SUFFIX, is_outline_shell
    from charanim_usd.usd.skinning import UsdSkelEvaluator
    from charanim_usd.usd.stage import open_stage
    from charanim_usd.usd.template import read_template

    tpl = read_template(path)
    stage = open_stage(path, "textured stage")
    evaluator = UsdSkelEvaluator(stage, tpl.skel_root_path)
    n_joints = len(tpl.joints)
    identity = Vt.Matrix4dArray([Gf.Matrix4d(1.0)] * n_joints)
    posed_xf = {t: evaluator.skinning_transforms(tpl.skeleton_path, [t])[0] for t in times}
    earliest = Usd.TimeCode.EarliestTime()
    angles = stored_pose_angles(stage.GetPrimAtPath(tpl.skel_root_path))
    drawn = []
    corners, posed, sts, colour, offsets, texture_path = [], {t: [] for t in times}, [], None, [], None
    joint_flags = extremity_joints(tpl.joint_names, tpl.parents, tpl.bind_transforms[:, 3, :3])
    extremities = {k: [] for k in joint_flags}
    for m in tpl.meshes:
        prim = stage.GetPrimAtPath(m.path)
        if is_outline_shell(prim):
            continue
        where = f"{path}: {m.path}"
        mesh = UsdGeom.Mesh(prim)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(earliest), dtype=np.int64)
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(earliest), dtype=np.int64)
        tri_fv, _ = triangulate(counts, np.arange(len(indices)), where)
        tris = indices[tri_fv]
        points = np.asarray(mesh.GetPointsAttr().Get(earliest), dtype=np.float64)
        rest = tpl.to_front(evaluator.skinned_points(m.path, points, identity, earliest))
        a, b, c = (rest[tris[:, k]] for k in range(3))
        if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:  # inward winding: reverse
            tri_fv, tris = tri_fv[:, ::-1], tris[:, ::-1]
        corners.append(rest[tris])
        if angles:
            drawn.append(pose_front(tpl, rest, m.joint_indices, m.joint_weights, angles)[tris])
        dominant = _dominant_joint(m)
        for k, flag in joint_flags.items():
            extremities[k].append(flag[dominant][tris].all(axis=1))
        for t, xf in posed_xf.items():
            posed[t].append(tpl.to_front(evaluator.skinned_points(m.path, points, xf, t))[tris])
        tex, name = _bound_texture(prim, where)
        texture_path = texture_path or tex
        sts.append(_corner_st(prim, name, tri_fv, tris, where))
        shell = stage.GetPrimAtPath(prim.GetPath().GetParentPath().AppendChild(prim.GetName() + SHELL_SUFFIX))
        if shell and is_outline_shell(shell):
            colour = _shell_colour(stage, shell)
            sp = np.asarray(UsdGeom.Mesh(shell).GetPointsAttr().Get(earliest), dtype=np.float64)
            shell_front = tpl.to_front(evaluator.skinned_points(str(shell.GetPath()), sp, identity, earliest))
            offsets.append(np.percentile(np.linalg.norm(shell_front - rest, axis=1), 10))
    pixels, _ = read_image(texture_path)
    drawing, mask, p2s = _drawing(stage, tpl, path)
    pixel = float(np.sqrt(abs(np.linalg.det(np.asarray(p2s)[:2, :2]))))
    return ViewStage(
        corners=np.concatenate(corners),
        posed={t: np.concatenate(v) for t, v in posed.items()},
        corner_st=np.concatenate(sts),
        texture=pixels[..., :3],
        drawing=drawing,
        mask=mask,
        pixel_to_stage=np.asarray(p2s, dtype=np.float64),
        outline_colour=colour,
        outline_px=float(np.mean(offsets)) / pixel if offsets else 0.0,
        time_range=(float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode())),
        extremities={k: np.concatenate(v) for k, v in extremities.items()},
        drawn=np.concatenate(drawn) if drawn else None,
    )


def _dominant_joint(mesh) -> np.ndarray:
    """(n,) int: the skeleton joint of each point's largest skinning weight."""
    idx = np.asarray(mesh.joint_indices, dtype=np.int64)
    best = np.argmax(np.asarray(mesh.joint_weights, dtype=np.float64), axis=1)
    return idx[np.arange(len(idx)), best]
