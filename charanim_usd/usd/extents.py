"""Bounds of skinned characters: rest extents of Gprims that lack one, animated extents of a SkelRoot.

Viewers frame and cull with ``extent`` and ``extentsHint``; the values authored here are exactly what
``UsdGeom.Boundable.ComputeExtentFromPlugins`` and ``UsdGeom.ModelAPI.ComputeExtentsHint`` give on the
composed stage, so validators comparing the authored bounds with the computed ones agree.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from charanim_usd.errors import CharanimError
from charanim_usd.usd.variants import VARIANT_SET

__all__ = ["author_missing_extents", "author_animated_extents"]


def author_missing_extents(stage, root_path) -> None:
    """Author the rest ``extent`` of every Gprim under ``root_path`` that has none (e.g. CesiumMan's mesh).

    Viewers frame and cull with it, UsdSkel pads the SkelRoot's bound with it, and validators
    (``charanim validate``, NVIDIA's ExtentsChecker) report its absence; the input asset is left as it
    is, the value goes into the edit target. Gprims with time-sampled points are left alone.
    """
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


def _extent(boundable, t) -> np.ndarray:
    """``ComputeExtentFromPlugins`` at time ``t``, shape (2, 3) float32."""
    value = UsdGeom.Boundable.ComputeExtentFromPlugins(boundable, Usd.TimeCode(t))
    if value is None or len(value) != 2:
        raise CharanimError(f"{boundable.GetPath()}: USD could not compute its extent at time {t}")
    return np.asarray(value, dtype=np.float32)


def _extents_hint(model, purposes, t) -> np.ndarray:
    """``ComputeExtentsHint`` at time ``t``, one box per purpose, shape (P, 2, 3) float32.

    Purposes past the last non-empty one are empty boxes (``ComputeExtentsHint`` drops them).
    """
    cache = UsdGeom.BBoxCache(Usd.TimeCode(t), purposes, useExtentsHint=False)
    value = np.asarray(model.ComputeExtentsHint(cache), dtype=np.float32).reshape(-1, 2, 3)
    full = np.tile(
        np.array([[np.finfo(np.float32).max] * 3, [-np.finfo(np.float32).max] * 3], dtype=np.float32),
        (len(purposes), 1, 1),
    )
    full[: len(value)] = value
    return full


def _union(arrays) -> np.ndarray:
    """Union of boxes, shape (..., 2, 3) each: the min of the mins, the max of the maxes."""
    a = np.stack(arrays)
    return np.stack([a[:, ..., 0, :].min(axis=0), a[:, ..., 1, :].max(axis=0)], axis=-2)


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
      stage by reference (:func:`charanim_usd.usd.variants.author_motion_variants`): variant opinions
      are stronger than referenced ones (LIVRPS).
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

    found = []  # (variant or None, its time codes, (skeleton extents, root extents, extents hints))
    for name in variants or [None]:
        if vset is not None:
            vset.SetVariantSelection(name)
        codes = sorted(float(t) for t in times[name]) if per_variant else union_codes
        boxes = (
            np.stack([_extent(skel, t) for t in codes]),
            np.stack([_extent(root, t) for t in codes]),
            np.stack([_extents_hint(model, purposes, t) for t in codes]),
        )
        found.append((name, codes, boxes))
    if not per_variant and len(found) > 1:
        found = [(None, found[0][1], tuple(_union([f[2][i] for f in found]) for i in range(3)))]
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

    Parameters
    ----------
    layer : pxr.Sdf.Layer
    root_spec, skel_spec : pxr.Sdf.Path
        The SkelRoot's and the Skeleton's spec paths (inside a variant, or not).
    codes : sequence of float, length T
    skel_ext, root_ext : ndarray, shape (T, 2, 3)
    hints : ndarray, shape (T, P, 2, 3)
        One box per purpose; the trailing purposes that bound nothing at any time are dropped, as
        ``ComputeExtentsHint`` does.
    """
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
