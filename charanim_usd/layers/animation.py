"""Animate a UsdSkel character with BVH motions: retarget and write SkelAnimations into a new stage.

The output stage never modifies the input: its root layer brings the input in by a path relative to
the output file, as a *sublayer* for one motion, and by a *reference* to the input's root prim for
several (when the input has one root prim, as an asset does; else as a sublayer), so that each
variant's bounds are stronger than the input's own (below), and adds, in its own (stronger) layer:

* upAxis and metersPerUnit copied from the input (a sublayer's stage metadata is not used), the
  default prim, and the time metadata: ``timeCodesPerSecond = framesPerSecond`` = the first
  motion's frame rate (or ``fps``), ``startTimeCode = 0``, ``endTimeCode`` = the last frame of the
  longest motion, so a player runs every motion at its real speed (a motion at another rate has its
  samples at ``frame * timeCodesPerSecond / its fps``).
* a SkelAnimation ``<SkelRoot>/CharanimMotion`` (the Skeleton's joint order, float3 translations,
  quatf rotations per frame, half3 scales constant), bound to the Skeleton with
  ``skel:animationSource`` (SkelBindingAPI applied), which overrides any binding of the input.
* time-sampled bounds at every time code of the motions: the Skeleton's ``extent`` and the SkelRoot's
  ``extent`` and ``extentsHint``, exactly what ``UsdGeom.Boundable.ComputeExtentFromPlugins`` and
  ``UsdGeom.ModelAPI.ComputeExtentsHint`` give for the animated pose (:func:`author_animated_extents`).
* with several motions, a variant set ``motion`` on the SkelRoot with one variant per motion, named
  after its file (made a valid variant name, unique); each variant holds its own
  ``CharanimMotion`` prim and that motion's bounds, so switching the variant switches the bound
  animation and its extents. The first motion is selected.

Retargeting is :mod:`charanim_usd.anim.retarget` (its docstring states the method and frames).
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from charanim_usd.anim.bvh import read_bvh, to_stage_space
from charanim_usd.anim.jointmap import build_joint_map, read_map_file
from charanim_usd.anim.retarget import Retargeter, detect_up_axis, facing_rotation, resample
from charanim_usd.usd.skel_writer import VARIANT_SET
from charanim_usd.errors import CharanimError, RetargetError
from charanim_usd.usd.stage import relative_asset_path, save_layer

__all__ = [
    "ANIMATION_NAME",
    "VARIANT_SET",
    "MotionResult",
    "retarget_motion",
    "parse_range",
    "variant_name",
    "animate_stage",
    "author_animated_extents",
    "single_root_prim",
]

log = logging.getLogger(__name__)

#: Name of the SkelAnimation prim written under the SkelRoot.
ANIMATION_NAME = "CharanimMotion"
_OUT_EXT = (".usd", ".usda", ".usdc")


@dataclass
class MotionResult:
    """One motion retargeted onto a character.

    Attributes
    ----------
    path : str
        The BVH file.
    joint_map : JointMap
    retargeted : Retargeted
        All frames of the motion.
    fps : float
        The motion's frame rate (``1 / Frame Time``, snapped to an integer within 0.1 %).
    up_axis : str
        Up axis used for the BVH (``"Y"`` or ``"Z"``).
    """

    path: str
    joint_map: object
    retargeted: object
    fps: float
    up_axis: str


def _fps(frame_time: float) -> float:
    fps = 1.0 / frame_time
    r = round(fps)
    return float(r) if r > 0 and abs(fps - r) <= 1e-3 * fps else fps


def _target_to_common(template, roles) -> np.ndarray:
    """Skeleton space -> common frame: the template's ``front`` then a quarter-turn fix from its roles."""
    front = np.asarray(template.front, dtype=np.float64)
    pts = template.bind_transforms[:, 3, :3] @ front[:3, :3] + front[3, :3]
    yaw = np.eye(4)
    yaw[:3, :3] = facing_rotation(pts, roles)
    return front @ yaw


def retarget_motion(
    bvh_path,
    template,
    user_map=None,
    map_path=None,
    in_place=False,
    up="auto",
    position_mode="auto",
    motion=None,
) -> MotionResult:
    """Read a BVH and retarget all its frames onto a template's skeleton.

    Parameters
    ----------
    bvh_path : str or path-like
    template : charanim_usd.usd.template.Template
    user_map : dict, optional
        Target joint -> source joint overrides (:func:`~charanim_usd.anim.retarget.read_map_file`).
    map_path : str, optional
        Names the map file in messages.
    in_place : bool
        Remove the root's horizontal travel.
    up : {"auto", "y", "z"}
        Up axis of the BVH; ``auto`` detects it from the spine.
    position_mode : {"auto", "replace", "delta"}
        Passed to :func:`~charanim_usd.anim.bvh.read_bvh`.
    motion : BVHMotion, optional
        An already read motion (then ``bvh_path`` only names it).

    Returns
    -------
    MotionResult

    Raises
    ------
    BVHParseError
        Malformed BVH.
    RetargetError
        No frames, no common joints, a bad user map.
    """
    if motion is None:
        motion = read_bvh(bvh_path, position_mode=position_mode)
    if motion.num_frames == 0:
        raise RetargetError(f"{bvh_path}: the motion has no frames")
    jm = build_joint_map(
        motion.joint_names,
        template.joint_names,
        user_map=user_map,
        target_paths=template.joints,
        map_path=map_path,
        source_path=str(bvh_path),
    )
    if up == "auto":
        up_axis = detect_up_axis(motion.rest_world_transforms()[:, 3, :3], jm.source_roles)
    else:
        up_axis = str(up).upper()
        if up_axis not in ("Y", "Z"):
            raise RetargetError(f"up axis must be auto, y or z, got {up!r}")
    sk = to_stage_space(motion, 1.0, up_axis)
    cs = facing_rotation(sk.bind[:, 3, :3], jm.source_roles)
    mt = _target_to_common(template, jm.target_roles)
    unmapped = jm.unmapped_target
    if unmapped:
        log.warning(
            "%s: %d of %d target joints have no source joint and keep their rest pose: %s",
            bvh_path,
            len(unmapped),
            len(jm.target_names),
            ", ".join(unmapped),
        )
    ground = None
    if template.meshes:
        weights = [m.joint_weights for m in template.meshes]
        k = max(w.shape[1] for w in weights)
        pad = lambda a, v: np.pad(a, ((0, 0), (0, k - a.shape[1])), constant_values=v)
        ground = (
            np.concatenate([m.points_bind for m in template.meshes]),
            np.concatenate([pad(m.joint_indices, 0) for m in template.meshes]),
            np.concatenate([pad(m.joint_weights, 0.0) for m in template.meshes]),
        )
    solver = Retargeter(
        motion.parents,
        sk.bind,
        template.parents,
        template.bind_transforms,
        jm.pairs,
        source_to_common=cs,
        target_to_common=mt,
        ground_points=ground,
    )
    result = solver.solve(sk.world_transforms(), in_place=in_place, frame_time=motion.frame_time)
    return MotionResult(
        path=str(bvh_path), joint_map=jm, retargeted=result, fps=_fps(motion.frame_time), up_axis=up_axis
    )


def parse_range(text, frames: int) -> slice:
    """Parse ``a:b`` (frame indices, half-open like a Python slice; ``a`` or ``b`` may be omitted).

    Raises
    ------
    RetargetError
        Not of that form, or selecting no frame of a ``frames``-frame motion.
    """
    m = re.fullmatch(r"\s*(-?\d*)\s*:\s*(-?\d*)\s*", str(text))
    if not m:
        raise RetargetError(f"--range must be a:b (frame indices, b excluded), got {text!r}")
    a = int(m.group(1)) if m.group(1) not in ("", "-") else None
    b = int(m.group(2)) if m.group(2) not in ("", "-") else None
    sl = slice(a, b)
    n = len(range(*sl.indices(frames)))
    if n == 0:
        raise RetargetError(f"--range {text} selects no frame of a {frames}-frame motion")
    return sl


def variant_name(stem: str, used) -> str:
    """A valid, unique variant name from a file stem (invalid characters become ``_``)."""
    name = re.sub(r"[^A-Za-z0-9_|\-]", "_", str(stem)) or "motion"
    cand, k = name, 0
    while cand in used:
        k += 1
        cand = f"{name}_{k}"
    return cand


def animate_stage(
    stage_path,
    motions,
    out_path,
    map_file=None,
    user_map=None,
    in_place=False,
    frame_range=None,
    fps=None,
    skel_root=None,
    up="auto",
    position_mode="auto",
) -> dict:
    """Retarget BVH motions onto a character stage and write a new, animated stage.

    Parameters
    ----------
    stage_path : str or path-like
        The character: a stage with a UsdSkel SkelRoot, Skeleton and skinned meshes. Not modified.
    motions : sequence of str or path-like
        BVH files; several become variants of the ``motion`` variant set.
    out_path : str or path-like
        ``.usd``, ``.usda`` or ``.usdc``; written atomically, after everything else succeeded.
    map_file : str or path-like, optional
        User joint map (JSON or YAML, :func:`~charanim_usd.anim.retarget.read_map_file`).
    user_map : dict, optional
        The same as a dict (applied after ``map_file``).
    in_place : bool
        Remove the root's horizontal travel.
    frame_range : str, optional
        ``a:b``, frames of each motion to keep (:func:`parse_range`).
    fps : float, optional
        Resample every motion to this rate (slerp rotations, lerp translations).
    skel_root : str, optional
        Prim path of the SkelRoot when the stage has several.
    up : {"auto", "y", "z"}
        Up axis of the BVH files.
    position_mode : {"auto", "replace", "delta"}

    Returns
    -------
    dict
        ``out`` (str), ``skel_root``, ``skeleton``, ``animation`` (prim path), ``time_codes_per_second``,
        ``end_time_code``, ``motions``: list of dicts (``file``, ``variant`` (or None), ``frames``,
        ``fps``, ``source_profile``, ``target_profile``, ``mapped``, ``unmapped``, ``hip_ratio``).

    Raises
    ------
    StageReadError, TemplateError
        The stage cannot be read as a rigged character.
    BVHParseError
        A malformed BVH.
    RetargetError
        No common joints, a bad map, range or fps.
    CharanimError
        A bad output path.
    """
    from pxr import Sdf, Usd, UsdGeom

    from charanim_usd.usd.skel_writer import bind_animation, set_stage_timing, write_animation
    from charanim_usd.usd.template import read_template

    out = Path(out_path)
    if out.suffix not in _OUT_EXT:
        raise CharanimError(f"{out}: output must end in .usd, .usda or .usdc")
    src = Path(stage_path)
    if out.exists() and src.exists() and os.path.samefile(out, src):
        raise CharanimError(f"{out}: the output would overwrite the input stage")
    motions = [str(m) for m in motions]
    if not motions:
        raise RetargetError("no motion given")
    if fps is not None and not (math.isfinite(float(fps)) and float(fps) > 0):
        raise RetargetError(f"--fps must be a positive number, got {fps}")
    umap = dict(read_map_file(map_file)) if map_file is not None else {}
    if user_map:
        umap.update(user_map)
    template = read_template(stage_path, skel_root=skel_root)

    results = []
    for m in motions:
        r = retarget_motion(
            m,
            template,
            user_map=umap or None,
            map_path=str(map_file) if map_file else None,
            in_place=in_place,
            up=up,
            position_mode=position_mode,
        )
        rt = r.retargeted
        t, q = rt.translations, rt.rotations
        if frame_range is not None:
            sl = parse_range(frame_range, rt.num_frames)
            t, q = t[sl], q[sl]
        rate = r.fps
        if fps is not None and abs(float(fps) - rate) > 1e-9:
            t, q = resample(t, q, rate, float(fps))
            rate = float(fps)
        results.append((r, t, q, rate))

    tcps = float(fps) if fps is not None else results[0][3]
    multi = len(results) > 1
    # --------------------------------------------------------------- author
    layer = Sdf.Layer.CreateAnonymous("charanim_animate.usda")
    # several motions: the input comes in by reference to its one root prim, so that each variant's
    # bounds (variant opinions) are stronger than the input's static ones; else (one motion, or an
    # input with several root prims) by sublayer
    referenced = single_root_prim(src) if multi else None
    if referenced is not None:
        spec = Sdf.CreatePrimInLayer(layer, referenced)
        spec.specifier = Sdf.SpecifierDef
        spec.referenceList.Prepend(Sdf.Reference(str(src.resolve()), referenced))
    else:
        layer.subLayerPaths.append(str(src.resolve()))
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, template.up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, template.meters_per_unit)
    in_layer = Sdf.Layer.FindOrOpen(str(src.resolve()))
    if in_layer is not None and in_layer.defaultPrim:
        layer.defaultPrim = in_layer.defaultPrim
    root_path = Sdf.Path(template.skel_root_path)
    anim_path = root_path.AppendChild(ANIMATION_NAME)
    k = 0
    while stage.GetPrimAtPath(anim_path):
        k += 1
        anim_path = root_path.AppendChild(f"{ANIMATION_NAME}_{k}")
    skel_prim = stage.GetPrimAtPath(template.skeleton_path)
    bind_animation(skel_prim, anim_path)
    _author_missing_extents(stage, root_path)
    ends = []
    info = []
    used: set = set()
    times_of: dict = {}
    vset = stage.GetPrimAtPath(root_path).GetVariantSets().AddVariantSet(VARIANT_SET) if multi else None
    for r, t, q, rate in results:
        codes = np.arange(len(t), dtype=np.float64) * (tcps / rate)
        ends.append(float(codes[-1]))
        vname = None
        if multi:
            vname = variant_name(Path(r.path).stem, used)
            used.add(vname)
            tmp = Usd.Stage.CreateInMemory()
            write_animation(tmp, "/Anim", template.joints, t, q, scales=r.retargeted.scales, time_codes=codes)
            _annotate(tmp.GetPrimAtPath("/Anim"), r, rate)
            vset.AddVariant(vname)
            dst = root_path.AppendVariantSelection(VARIANT_SET, vname).AppendChild(anim_path.name)
            if not Sdf.CopySpec(tmp.GetRootLayer(), Sdf.Path("/Anim"), layer, dst):
                raise CharanimError(f"{out}: could not write the animation of {r.path} into variant {vname}")
        else:
            write_animation(
                stage, anim_path, template.joints, t, q, scales=r.retargeted.scales, time_codes=codes
            )
            _annotate(stage.GetPrimAtPath(anim_path), r, rate)
        times_of[vname] = codes
        jm = r.joint_map
        info.append(
            {
                "file": r.path,
                "variant": vname,
                "frames": int(len(t)),
                "fps": rate,
                "source_profile": jm.source_profile,
                "target_profile": jm.target_profile,
                "mapped": len(jm.pairs),
                "unmapped": jm.unmapped_target,
                "hip_ratio": r.retargeted.hip_ratio,
            }
        )
    if multi:
        vset.SetVariantSelection(info[0]["variant"])
    set_stage_timing(stage, tcps, 0.0, max(ends))
    author_animated_extents(
        stage, root_path, template.skeleton_path, times_of, inside_variants=referenced is not None
    )

    # --------------------------------------------------------------- save with a relative asset path
    rel = relative_asset_path(src, out)
    final = Sdf.Layer.CreateAnonymous("charanim_out" + out.suffix)
    final.TransferContent(layer)
    if referenced is not None:
        final.GetPrimAtPath(referenced).referenceList.prependedItems = [Sdf.Reference(rel, referenced)]
    else:
        final.subLayerPaths.clear()
        final.subLayerPaths.append(rel)
    save_layer(final, out)
    return {
        "out": str(out),
        "skel_root": template.skel_root_path,
        "skeleton": template.skeleton_path,
        "animation": str(anim_path),
        "time_codes_per_second": tcps,
        "end_time_code": max(ends),
        "motions": info,
    }


def _author_missing_extents(stage, root_path) -> None:
    """Author the rest ``extent`` of every Gprim under the SkelRoot that has none (e.g. CesiumMan's mesh).

    Viewers frame and cull with it, UsdSkel pads the SkelRoot's bound with it, and validators
    (``charanim validate``, NVIDIA's ExtentsChecker) report its absence; the input asset is left as it
    is, the value goes into the output layer. Gprims with time-sampled points are left alone.
    """
    from pxr import Usd, UsdGeom

    for prim in Usd.PrimRange(stage.GetPrimAtPath(str(root_path))):
        if not prim.IsA(UsdGeom.Gprim):
            continue
        gprim = UsdGeom.Boundable(prim)
        points = prim.GetAttribute("points")
        if gprim.GetExtentAttr().HasAuthoredValue() or (points and points.GetNumTimeSamples() > 0):
            continue
        value = UsdGeom.Boundable.ComputeExtentFromPlugins(gprim, Usd.TimeCode.Default())
        if value is not None and len(value) == 2:
            gprim.CreateExtentAttr().Set(value)


def single_root_prim(stage):
    """The path of the stage's only root prim, or None if it has several (classes and overs counted).

    ``stage``: a ``Usd.Stage``, or a path to open. A reference to that prim brings in the whole stage,
    relationships included; with several root prims, a relationship from one to another would not
    survive a reference.
    """
    from pxr import Usd

    from charanim_usd.usd.stage import open_stage

    if not isinstance(stage, Usd.Stage):
        stage = open_stage(stage)
    roots = stage.GetPseudoRoot().GetFilteredChildren(Usd.PrimAllPrimsPredicate)
    return roots[0].GetPath() if len(roots) == 1 else None


def _annotate(prim, result, rate) -> None:
    """Record where a SkelAnimation came from (customData)."""
    prim.SetCustomDataByKey("charanim:sourceBvh", Path(result.path).name)
    prim.SetCustomDataByKey("charanim:fps", float(rate))
    prim.SetCustomDataByKey("charanim:sourceProfile", result.joint_map.source_profile or "")
    prim.SetCustomDataByKey("charanim:hipRatio", float(result.retargeted.hip_ratio))


def author_animated_extents(stage, root_path, skeleton_path, times, inside_variants=False) -> None:
    """Author the animated bounds of a SkelRoot and its Skeleton at every time code.

    At each time code the Skeleton's ``extent`` is ``UsdGeom.Boundable.ComputeExtentFromPlugins`` of the
    Skeleton (its animated joints), the SkelRoot's ``extent`` that of the SkelRoot (UsdSkel: the joints
    padded by the skinned meshes' rest extents) and its ``extentsHint``
    ``UsdGeom.ModelAPI.ComputeExtentsHint`` (per purpose, from a ``UsdGeom.BBoxCache`` at that time),
    so viewers frame and cull the moving character without skinning it. Everything is computed before
    anything is authored, on the stage as composed with the animation bound.

    With a ``motion`` variant set there are two cases:

    * ``inside_variants``: each variant's bounds at its own time codes, authored *inside* that
      variant, exact whichever motion is selected. Right only when the character comes into the
      stage by reference (as :func:`animate_stage` and ``charanim batch`` write it with several
      motions): variant opinions are stronger than referenced ones (LIVRPS).
    * otherwise: the union over the variants at each time code of all of them (a motion shorter than
      another holds its last pose), authored as local opinions of the edit target. For a character
      *sublayered* into the stage: its layers author ``extent`` on these prims as local opinions of
      the same layer stack, stronger than any variant opinion, so per-variant bounds would be
      ignored. The union bounds every motion but is larger than the selected motion's bound
      (validators that compare the extent with the posed bound flag it).

    Parameters
    ----------
    stage : pxr.Usd.Stage
        Edit target: the animation layer.
    root_path, skeleton_path : str or pxr.Sdf.Path
    times : dict of (str or None) to iterable of float
        Each ``motion`` variant's time codes; ``{None: codes}`` without a variant set.
    inside_variants : bool
        Author each variant's bounds inside it (else the union, as local opinions).

    Raises
    ------
    CharanimError
        USD cannot compute a bound.
    """
    from pxr import Sdf, Usd, UsdGeom

    root_prim = stage.GetPrimAtPath(str(root_path))
    skel = UsdGeom.Boundable(stage.GetPrimAtPath(str(skeleton_path)))
    root = UsdGeom.Boundable(root_prim)
    model = UsdGeom.ModelAPI(root_prim)
    purposes = UsdGeom.Imageable.GetOrderedPurposeTokens()
    variants = [name for name in times if name is not None]
    per_variant = bool(inside_variants and variants)
    union_codes = sorted({float(t) for codes in times.values() for t in codes})
    vset = root_prim.GetVariantSets().GetVariantSet(VARIANT_SET) if variants else None
    selected = vset.GetVariantSelection() if vset is not None else None

    def compute(boundable, t):
        value = UsdGeom.Boundable.ComputeExtentFromPlugins(boundable, Usd.TimeCode(t))
        if value is None or len(value) != 2:
            raise CharanimError(f"{boundable.GetPath()}: USD could not compute its extent at time {t}")
        return np.asarray(value, dtype=np.float32)

    def hint(t):
        cache = UsdGeom.BBoxCache(Usd.TimeCode(t), purposes, useExtentsHint=False)
        value = np.asarray(model.ComputeExtentsHint(cache), dtype=np.float32).reshape(-1, 2, 3)
        full = np.tile(
            np.array([[np.finfo(np.float32).max] * 3, [-np.finfo(np.float32).max] * 3], dtype=np.float32),
            (len(purposes), 1, 1),
        )
        full[: len(value)] = value  # purposes past the last non-empty one are empty boxes
        return full

    found = []  # (variant or None, its time codes, (skeleton extents, root extents, extents hints))
    for name in variants or [None]:
        if vset is not None:
            vset.SetVariantSelection(name)
        codes = sorted(float(t) for t in times[name]) if per_variant else union_codes
        found.append(
            (
                name,
                codes,
                (
                    np.stack([compute(skel, t) for t in codes]),
                    np.stack([compute(root, t) for t in codes]),
                    np.stack([hint(t) for t in codes]),
                ),
            )
        )
    if not per_variant and len(found) > 1:

        def union(arrays):  # (..., 2, 3) boxes: min of the mins, max of the maxes
            a = np.stack(arrays)
            return np.stack([a[:, ..., 0, :].min(axis=0), a[:, ..., 1, :].max(axis=0)], axis=-2)

        found = [(None, found[0][1], tuple(union([f[2][i] for f in found]) for i in range(3)))]
    # the specs of the edit target's layer, at the stage's time codes (the root layer's own)
    layer, owner = stage.GetEditTarget().GetLayer(), Sdf.Path(str(root_path))
    for name, codes, boxes in found:
        spec_root = owner.AppendVariantSelection(VARIANT_SET, name) if per_variant else owner
        spec_skel = Sdf.Path(str(skeleton_path)).ReplacePrefix(owner, spec_root)
        _set_extents(layer, spec_root, spec_skel, codes, *boxes)
    if vset is not None:
        vset.SetVariantSelection(selected)


def _set_extents(layer, root_spec, skel_spec, codes, skel_ext, root_ext, hints) -> None:
    """Author the bounds found by :func:`author_animated_extents` as time samples of specs in ``layer``.

    ``root_spec``, ``skel_spec``: the SkelRoot's and the Skeleton's spec paths (inside a variant, or not).
    """
    from pxr import Sdf, UsdGeom, Vt

    # as ComputeExtentsHint does, drop the trailing purposes that bound nothing (at any time here)
    nonempty = (hints[:, :, 0, :] <= hints[:, :, 1, :]).all(axis=-1).any(axis=0)
    hints = hints[:, : int(np.flatnonzero(nonempty).max()) + 1 if nonempty.any() else 1]
    for path, name, values in (
        (skel_spec, UsdGeom.Tokens.extent, skel_ext),
        (root_spec, UsdGeom.Tokens.extent, root_ext),
        (root_spec, UsdGeom.Tokens.extentsHint, hints.reshape(len(codes), -1, 3)),
    ):
        prim = layer.GetPrimAtPath(path) or Sdf.CreatePrimInLayer(layer, path)
        attr = prim.attributes.get(name) or Sdf.AttributeSpec(
            prim, name, Sdf.ValueTypeNames.Float3Array, Sdf.VariabilityVarying, declaresCustom=False
        )
        for t, v in zip(codes, values):
            layer.SetTimeSample(attr.path, float(t), Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(v)))
