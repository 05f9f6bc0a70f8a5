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
  ``UsdGeom.ModelAPI.ComputeExtentsHint`` give for the animated pose
  (:func:`charanim_usd.usd.extents.author_animated_extents`).
* with several motions, a variant set ``motion`` on the SkelRoot with one variant per motion, named
  after its file (made a valid variant name, unique); each variant holds its own
  ``CharanimMotion`` prim and that motion's bounds, so switching the variant switches the bound
  animation and its extents. The first motion is selected (:mod:`charanim_usd.usd.variants`).

The arrays (BVH -> joint map -> retargeted joint transforms, frame range, resampling, time codes) come
from :mod:`charanim_usd.anim.pipeline`; retargeting is :mod:`charanim_usd.anim.retarget` (its docstring
states the method and frames). This module reads the stage, authors the layer and saves it.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path

from charanim_usd.anim.pipeline import check_fps, retarget_clips, user_joint_map
from charanim_usd.errors import CharanimError, RetargetError
from charanim_usd.usd.extents import author_animated_extents, author_missing_extents
from charanim_usd.usd.skel_writer import (
    FPS_KEY,
    HIP_RATIO_KEY,
    SOURCE_BVH_KEY,
    SOURCE_PROFILE_KEY,
    bind_animation,
    set_stage_timing,
    write_animation,
)
from charanim_usd.usd.guard import guard_stage_outputs
from charanim_usd.usd.stage import check_layer_name, relative_asset_path, save_layer
from charanim_usd.usd.variants import author_motion_variants, set_character, single_root_prim, variant_name

__all__ = ["ANIMATION_NAME", "animate_stage", "joint_map_for"]

#: Name of the SkelAnimation prim written under the SkelRoot.
ANIMATION_NAME = "CharanimMotion"
_OUT_EXT = (".usd", ".usda", ".usdc")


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
        User joint map (JSON or YAML, :func:`~charanim_usd.anim.jointmap.read_map_file`).
    user_map : dict, optional
        The same as a dict (applied after ``map_file``).
    in_place : bool
        Remove the root's horizontal travel.
    frame_range : str, optional
        ``a:b``, frames of each motion to keep (:func:`~charanim_usd.anim.pipeline.parse_range`).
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
    from pxr import Sdf

    from charanim_usd.usd.template import read_template

    out, src = _check_paths(stage_path, check_layer_name(out_path))
    motions = [str(m) for m in motions]
    if not motions:
        raise RetargetError("no motion given")
    guard_stage_outputs([("-o", out)], inputs=[*motions, map_file], stages=[stage_path])
    check_fps(fps)
    umap = user_joint_map(map_file, user_map)
    # the retargeter's ground contact averages points by their weights, taken as a partition of unity
    template = read_template(stage_path, skel_root=skel_root).normalized()
    clips, tcps = retarget_clips(
        motions,
        template,
        user_map=umap or None,
        map_path=str(map_file) if map_file else None,
        in_place=in_place,
        frame_range=frame_range,
        fps=fps,
        up=up,
        position_mode=position_mode,
    )
    multi = len(clips) > 1
    end = max(float(c.time_codes[-1]) for c in clips)

    referenced = single_root_prim(src) if multi else None
    layer, stage = _compose(src, template, referenced)
    root_path = Sdf.Path(template.skel_root_path)
    anim_path = _free_child(stage, root_path, ANIMATION_NAME)
    bind_animation(stage.GetPrimAtPath(template.skeleton_path), anim_path)
    author_missing_extents(stage, root_path)
    if multi:
        info = _author_variants(stage, template, anim_path, clips, (tcps, 0.0, end), referenced is not None)
    else:
        (clip,) = clips
        _write_clip(stage, anim_path, template.joints, clip)
        info = [_clip_info(clip, None)]
        set_stage_timing(stage, tcps, 0.0, end)
        author_animated_extents(stage, root_path, template.skeleton_path, {None: clip.time_codes})

    final = Sdf.Layer.CreateAnonymous("charanim_out" + out.suffix)
    final.TransferContent(layer)
    set_character(final, relative_asset_path(src, out), referenced)
    save_layer(final, out)
    return {
        "out": str(out),
        "skel_root": template.skel_root_path,
        "skeleton": template.skeleton_path,
        "animation": str(anim_path),
        "time_codes_per_second": tcps,
        "end_time_code": end,
        "motions": info,
    }


def _check_paths(stage_path, out_path):
    """The output and input paths, once the output is a USD layer path that is not the input."""
    out = Path(out_path)
    if out.suffix not in _OUT_EXT:
        raise CharanimError(f"{out}: output must end in .usd, .usda or .usdc")
    src = Path(stage_path)
    if out.exists() and src.exists() and os.path.samefile(out, src):
        raise CharanimError(f"{out}: the output would overwrite the input stage")
    return out, src


def _compose(src: Path, template, referenced):
    """The anonymous layer being written and its stage, composed with the input at its absolute path.

    The saved layer refers to the input relatively (:func:`animate_stage` re-points it). With
    ``referenced`` (several motions, an input with one root prim) the input comes in by reference to
    that prim, so that each variant's bounds (variant opinions) are stronger than the input's static
    ones; else by sublayer. upAxis, metersPerUnit and the default prim are the input's.
    """
    from pxr import Sdf, Usd, UsdGeom

    layer = Sdf.Layer.CreateAnonymous("charanim_animate.usda")
    set_character(layer, str(src.resolve()), referenced)
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, template.up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, template.meters_per_unit)
    in_layer = Sdf.Layer.FindOrOpen(str(src.resolve()))
    if in_layer is not None and in_layer.defaultPrim:
        layer.defaultPrim = in_layer.defaultPrim
    return layer, stage


def _author_variants(stage, template, anim_path, clips, timing, inside_variants: bool) -> list:
    """One ``motion`` variant per clip, named after its file; returns the clips' reports."""
    used: set = set()
    variants, info = [], []
    for clip in clips:
        name = variant_name(Path(clip.motion.path).stem, used)
        used.add(name)
        variants.append((name, partial(_copy_clip, stage, anim_path, template.joints, clip)))
        info.append(_clip_info(clip, name))
    author_motion_variants(
        stage, template.skel_root_path, template.skeleton_path, anim_path, variants, timing, inside_variants
    )
    return info


def _free_child(stage, parent, name):
    """``parent/name``, or ``parent/name_<k>`` with the first ``k`` naming no prim of the stage."""
    path = parent.AppendChild(name)
    k = 0
    while stage.GetPrimAtPath(path):
        k += 1
        path = parent.AppendChild(f"{name}_{k}")
    return path


def _write_clip(stage, anim_path, joints, clip) -> None:
    """Author a clip as the SkelAnimation ``anim_path`` in the stage's edit target, with its source."""
    write_animation(
        stage,
        anim_path,
        joints,
        clip.translations,
        clip.rotations,
        scales=clip.motion.retargeted.scales,
        time_codes=clip.time_codes,
    )
    _annotate(stage.GetPrimAtPath(anim_path), clip.motion, clip.fps)


def _copy_clip(stage, anim_path, joints, clip) -> None:
    """Author a clip as :func:`_write_clip` does, at the spec path the edit target maps ``anim_path`` to
    (inside a variant): written on a scratch stage, then copied into the layer as one prim spec."""
    from pxr import Sdf, Usd

    target = stage.GetEditTarget()
    dst = target.MapToSpecPath(anim_path)
    scratch = Usd.Stage.CreateInMemory()
    _write_clip(scratch, "/Anim", joints, clip)
    if not Sdf.CopySpec(scratch.GetRootLayer(), Sdf.Path("/Anim"), target.GetLayer(), dst):
        raise CharanimError(f"could not write the animation of {clip.motion.path} into {dst}")


def _clip_info(clip, variant) -> dict:
    """What :func:`animate_stage` reports about one motion."""
    jm = clip.motion.joint_map
    return {
        "file": clip.motion.path,
        "variant": variant,
        "frames": int(len(clip.translations)),
        "fps": clip.fps,
        "source_profile": jm.source_profile,
        "target_profile": jm.target_profile,
        "mapped": len(jm.pairs),
        "unmapped": jm.unmapped_target,
        "hip_ratio": clip.motion.retargeted.hip_ratio,
    }


def _annotate(prim, result, rate) -> None:
    """Record where a SkelAnimation came from (customData)."""
    prim.SetCustomDataByKey(SOURCE_BVH_KEY, Path(result.path).name)
    prim.SetCustomDataByKey(FPS_KEY, float(rate))
    prim.SetCustomDataByKey(SOURCE_PROFILE_KEY, result.joint_map.source_profile or "")
    prim.SetCustomDataByKey(HIP_RATIO_KEY, float(result.retargeted.hip_ratio))


def joint_map_for(bvh, target, map_file=None, skel_root=None):
    """The :class:`~charanim_usd.anim.jointmap.JointMap` of a BVH file onto a character stage: the map
    :func:`animate_stage` retargets with (``charanim retarget-map`` prints it).

    Parameters
    ----------
    bvh : path-like
        The motion.
    target : path-like
        The character (a template or a fitted stage).
    map_file : path-like, optional
        A user joint map (JSON) that overrides the automatic one.
    skel_root : str, optional
        The SkelRoot to use when the stage has several.
    """
    from charanim_usd.anim.bvh import read_bvh
    from charanim_usd.anim.pipeline import motion_joint_map
    from charanim_usd.usd.template import read_template

    user = user_joint_map(map_file)  # the map file read as animate_stage reads it
    motion = read_bvh(bvh)
    template = read_template(target, skel_root=skel_root)
    return motion_joint_map(motion, template, user_map=user, map_path=map_file, source_path=bvh)
