"""The ``motion`` variant set: one variant per motion on a SkelRoot, each with its animation and bounds.

A stage with several motions holds, on the SkelRoot, a variant set :data:`VARIANT_SET` with one
variant per motion. Every variant puts its SkelAnimation at the same prim path, the one the Skeleton's
``skel:animationSource`` targets, and holds that motion's animated bounds, so switching the variant
switches the bound animation and its extents. The first motion is selected.

A DCC importer without variant selection (Blender's) reaches every motion through the per-motion root
stages of :func:`write_motion_stages`: ``character.walk.usda`` sublayers ``character.usda``, selects
its variant and carries that motion's time range.

The bounds can live inside the variants only when the character comes into the stage by reference
(variant opinions are stronger than referenced ones, weaker than a sublayer's local opinions):
:func:`set_character` brings it in by reference to its root prim when it has one root prim, as an
asset does, else as a sublayer (:func:`charanim_usd.usd.extents.author_animated_extents`).
"""

from __future__ import annotations

import re

from pxr import Sdf, Usd, UsdSkel

__all__ = [
    "VARIANT_SET",
    "variant_name",
    "single_root_prim",
    "set_character",
    "author_motion_variants",
    "motion_variants",
    "write_motion_stages",
]

#: Name of the variant set holding several motions on a SkelRoot (one variant per motion).
VARIANT_SET = "motion"


def variant_name(stem: str, used) -> str:
    """A valid, unique variant name from a file stem (invalid characters become ``_``)."""
    name = re.sub(r"[^A-Za-z0-9_|\-]", "_", str(stem)) or "motion"
    cand, k = name, 0
    while cand in used:
        k += 1
        cand = f"{name}_{k}"
    return cand


def single_root_prim(stage):
    """The path of the stage's only root prim, or None if it has several (classes and overs counted).

    ``stage``: a ``Usd.Stage``, or a path to open. A reference to that prim brings in the whole stage,
    relationships included; with several root prims, a relationship from one to another would not
    survive a reference.
    """
    from charanim_usd.usd.stage import open_stage

    if not isinstance(stage, Usd.Stage):
        stage = open_stage(stage)
    roots = stage.GetPseudoRoot().GetFilteredChildren(Usd.PrimAllPrimsPredicate)
    return roots[0].GetPath() if len(roots) == 1 else None


def set_character(layer, asset_path: str, root_prim=None) -> None:
    """Bring the character into ``layer``, or point it at another asset path when it is there already.

    Parameters
    ----------
    layer : pxr.Sdf.Layer
    asset_path : str
        The character's layer as ``layer`` refers to it.
    root_prim : str or pxr.Sdf.Path, optional
        The character's only root prim (:func:`single_root_prim`): ``layer`` defines that prim with a
        reference to it. None: the character becomes ``layer``'s only sublayer.
    """
    if root_prim is None:
        layer.subLayerPaths.clear()
        layer.subLayerPaths.append(asset_path)
        return
    spec = layer.GetPrimAtPath(root_prim) or Sdf.CreatePrimInLayer(layer, root_prim)
    spec.specifier = Sdf.SpecifierDef
    spec.referenceList.prependedItems = [Sdf.Reference(asset_path, root_prim)]


def author_motion_variants(
    stage, root_path, skeleton_path, animation_path, variants, timing, inside_variants: bool
) -> list:
    """Author the ``motion`` variant set on the SkelRoot, the stage's timing and each variant's bounds.

    The Skeleton is expected bound to ``animation_path`` already (outside the variants).

    Parameters
    ----------
    stage : pxr.Usd.Stage
        Edit target: the layer being written.
    root_path, skeleton_path, animation_path : str or pxr.Sdf.Path
        The SkelRoot, its Skeleton, and the SkelAnimation path every variant authors.
    variants : sequence of (str, callable)
        Each variant's name (:func:`variant_name`) and a function of no argument that authors its
        SkelAnimation at ``animation_path``; it runs with the variant selected and the variant as the
        edit target.
    timing : tuple of float
        ``(time codes per second, start, end)`` of the stage, set before the bounds are computed: a
        motion layer whose rate differs from the stage's has its times scaled.
    inside_variants : bool
        Author each variant's bounds inside it (the character comes in by reference), else their union
        as local opinions (:func:`~charanim_usd.usd.extents.author_animated_extents`).

    Returns
    -------
    list of str
        The variant names, in order; the first is selected.
    """
    from charanim_usd.usd.extents import author_animated_extents
    from charanim_usd.usd.skel_writer import set_stage_timing

    vset = stage.GetPrimAtPath(str(root_path)).GetVariantSets().AddVariantSet(VARIANT_SET)
    names = []
    for name, author in variants:
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            author()
        names.append(name)
    vset.SetVariantSelection(names[0])
    set_stage_timing(stage, *timing)
    # each variant's time codes as this stage maps them
    times = {}
    for name in names:
        vset.SetVariantSelection(name)
        anim = UsdSkel.Animation(stage.GetPrimAtPath(str(animation_path)))
        times[name] = anim.GetRotationsAttr().GetTimeSamples() or [0.0]
    vset.SetVariantSelection(names[0])
    author_animated_extents(stage, root_path, skeleton_path, times, inside_variants=inside_variants)
    return names


def motion_variants(stage) -> dict:
    """Prim path -> variant names of every prim of ``stage`` with a :data:`VARIANT_SET` variant set."""
    found = {}
    for prim in stage.Traverse():
        vsets = prim.GetVariantSets()
        if vsets.HasVariantSet(VARIANT_SET):
            found[prim.GetPath()] = list(vsets.GetVariantSet(VARIANT_SET).GetVariantNames())
    return found


def _animation_time_range(stage) -> tuple:
    """(first, last) time sample of the stage's SkelAnimations as composed, or None without samples."""
    times = []
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Animation):
            anim = UsdSkel.Animation(prim)
            for attr in (anim.GetRotationsAttr(), anim.GetTranslationsAttr(), anim.GetScalesAttr()):
                samples = attr.GetTimeSamples()
                if samples:
                    times += [samples[0], samples[-1]]
    return (min(times), max(times)) if times else None


def write_motion_stages(root_path) -> list:
    """One root stage per motion beside a root stage with a ``motion`` variant set.

    ``<stem>.<variant><suffix>`` (``character.walk.usda`` beside ``character.usda``) sublayers the root
    stage, selects that variant on every prim that has the variant set, and sets the stage's time range
    to that motion's (its animated bounds are the variant's). A stage without the variant set (one
    motion) gets none.

    Parameters
    ----------
    root_path : path-like
        A ``.usda`` or ``.usdc`` root stage.

    Returns
    -------
    list of pathlib.Path
        The stages written, in variant order.
    """
    from pathlib import Path

    from charanim_usd.usd.stage import copy_stage_metadata, new_layer_stage, open_stage, save_layer

    root_path = Path(root_path)
    stage = open_stage(root_path)
    found = motion_variants(stage)
    if not found:
        return []
    names = next(iter(found.values()))
    written = []
    for name in names:
        out = root_path.with_name(f"{root_path.stem}.{name}{root_path.suffix}")
        motion = new_layer_stage(out, [root_path])
        copy_stage_metadata(stage, motion)
        for path, variants in found.items():
            if name in variants:
                motion.OverridePrim(path).GetVariantSet(VARIANT_SET).SetVariantSelection(name)
        span = _animation_time_range(motion)
        if span is not None:
            motion.SetStartTimeCode(span[0])
            motion.SetEndTimeCode(span[1])
        save_layer(motion.GetRootLayer(), out)
        written.append(out)
    return written
