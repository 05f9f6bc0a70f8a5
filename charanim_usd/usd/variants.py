"""The ``motion`` variant set: one variant per motion on a SkelRoot, each with its animation and bounds.

A stage with several motions holds, on the SkelRoot, a variant set :data:`VARIANT_SET` with one
variant per motion. Every variant puts its SkelAnimation at the same prim path, the one the Skeleton's
``skel:animationSource`` targets, and holds that motion's animated bounds, so switching the variant
switches the bound animation and its extents. The first motion is selected.

The bounds can live inside the variants only when the character comes into the stage by reference
(variant opinions are stronger than referenced ones, weaker than a sublayer's local opinions):
:func:`set_character` brings it in by reference to its root prim when it has one root prim, as an
asset does, else as a sublayer (:func:`charanim_usd.usd.extents.author_animated_extents`).
"""

from __future__ import annotations

import re

from pxr import Sdf, Usd, UsdSkel

__all__ = ["VARIANT_SET", "variant_name", "single_root_prim", "set_character", "author_motion_variants"]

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
