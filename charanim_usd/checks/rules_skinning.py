"""Skinning rules: joint influences and weights, skeletons and animations, our LBS against UsdSkel.

The influence rules read the authored primvars themselves (``UsdSkel.BindingAPI``) rather than
through :func:`charanim_usd.usd.skinning.read_skinning`: they report what that reader would
reject. ``lbs-vs-usdskel`` goes through :func:`charanim_usd.checks.verify.verify_stage`.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.checks.findings import Finding, Rule
from charanim_usd.errors import CharanimError

__all__ = [
    "RULES",
    "WEIGHT_SUM_TOLERANCE",
    "rule_skin_influences",
    "rule_skin_weights",
    "rule_skin_joint_indices",
    "rule_skel_joints",
    "rule_lbs_vs_usdskel",
]

#: Largest allowed |sum of a point's weights - 1|.
WEIGHT_SUM_TOLERANCE = 1e-4


def _skinned_prims(ctx) -> list:
    """Prims authoring skinning influences (jointIndices or jointWeights primvars)."""
    out = []
    for p in ctx.prims:
        if p.HasAttribute("primvars:skel:jointIndices") or p.HasAttribute("primvars:skel:jointWeights"):
            ji = p.GetAttribute("primvars:skel:jointIndices")
            jw = p.GetAttribute("primvars:skel:jointWeights")
            if (ji and ji.HasAuthoredValue()) or (jw and jw.HasAuthoredValue()):
                out.append(p)
    return out


def _influences(ctx, prim):
    """(indices, weights, element size, interpolation, problems) of a prim's skinning primvars."""
    from pxr import UsdGeom, UsdSkel

    api = UsdSkel.BindingAPI(prim)
    ji_pv, jw_pv = api.GetJointIndicesPrimvar(), api.GetJointWeightsPrimvar()
    problems = []
    ji = jw = None
    if ji_pv and ji_pv.HasAuthoredValue():
        ji = np.asarray(ji_pv.Get(ctx.earliest), dtype=np.int64)
    if jw_pv and jw_pv.HasAuthoredValue():
        jw = np.asarray(jw_pv.Get(ctx.earliest), dtype=np.float64)
    if ji is None or jw is None:
        problems.append(
            f"{'jointWeights' if ji is not None else 'jointIndices'} is not authored "
            f"(primvars:skel:jointIndices and primvars:skel:jointWeights go together)"
        )
        return ji, jw, None, None, problems
    es_i, es_w = ji_pv.GetElementSize(), jw_pv.GetElementSize()
    in_i, in_w = ji_pv.GetInterpolation(), jw_pv.GetInterpolation()
    if es_i != es_w:
        problems.append(f"elementSize of jointIndices ({es_i}) and jointWeights ({es_w}) differ")
    if in_i != in_w:
        problems.append(f"interpolation of jointIndices ({in_i}) and jointWeights ({in_w}) differ")
    if in_i not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.constant):
        problems.append(f"interpolation is '{in_i}', UsdSkel supports 'vertex' or 'constant'")
    if len(ji) != len(jw):
        problems.append(f"{len(ji)} jointIndices but {len(jw)} jointWeights")
    if es_i < 1:
        problems.append(f"elementSize is {es_i}")
    if problems:
        return ji, jw, None, in_i, problems
    n = len(ctx.points(prim)) if prim.IsA(UsdGeom.PointBased) else None
    expected = es_i if in_i == UsdGeom.Tokens.constant else (None if n is None else n * es_i)
    if expected is not None and len(ji) != expected:
        what = "elementSize" if in_i == UsdGeom.Tokens.constant else f"{n} points x elementSize {es_i}"
        problems.append(f"{len(ji)} joint influences, expected {expected} ({what}, {in_i} interpolation)")
    if len(ji) % es_i:
        problems.append(f"{len(ji)} joint influences is not a multiple of elementSize {es_i}")
        return ji, jw, None, in_i, problems
    return ji, jw, es_i, in_i, problems


def rule_skin_influences(ctx) -> list:
    """Skinning primvars have consistent sizes and the mesh is bound.

    jointIndices and jointWeights authored together, with the same interpolation (vertex or
    constant) and elementSize; lengths = points x elementSize (vertex) or elementSize (constant);
    geomBindTransform finite and invertible; a skeleton bound (``skel:skeleton`` on the prim or an
    ancestor: warning otherwise, UsdSkel does not deform it).
    """
    from pxr import UsdSkel

    out = []
    name = "skin-influences"
    for prim in _skinned_prims(ctx):
        where = str(prim.GetPath())
        _, _, _, _, problems = _influences(ctx, prim)
        out.extend(Finding(name, "error", where, p) for p in problems)
        api = UsdSkel.BindingAPI(prim)
        gb = api.GetGeomBindTransformAttr()
        if gb and gb.HasAuthoredValue():
            m = np.array(gb.Get(ctx.earliest), dtype=np.float64)
            if not np.isfinite(m).all() or abs(np.linalg.det(m)) < 1e-12 * max(
                1.0, np.abs(m[:3, :3]).max() ** 3
            ):
                out.append(Finding(name, "error", where, "primvars:skel:geomBindTransform is not invertible"))
        if not api.GetInheritedSkeleton():
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    "joint influences are authored but no skeleton is bound (skel:skeleton on the "
                    "prim or an ancestor): UsdSkel will not deform it",
                )
            )
    return out


def rule_skin_weights(ctx) -> list:
    """Joint weights are finite, non-negative and each point's weights sum to 1 (within 1e-4).

    UsdSkel does not renormalize weights: a point whose weights sum to s is scaled by s about the
    origin of skeleton space.
    """
    out = []
    name = "skin-weights"
    for prim in _skinned_prims(ctx):
        _, jw, es, _, _ = _influences(ctx, prim)
        if jw is None:
            continue
        where = str(prim.GetPath())
        finite = np.isfinite(jw)
        if not finite.all():
            k = int(np.flatnonzero(~finite)[0])
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{int((~finite).sum())} jointWeights are not finite (index {k}: {jw[k]!r})",
                )
            )
        neg = finite & (jw < 0)
        if neg.any():
            k = int(np.flatnonzero(neg)[0])
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{int(neg.sum())} jointWeights are negative (index {k}: {jw[k]:.6g})",
                )
            )
        if es is None:
            continue
        sums = jw.reshape(-1, es).sum(axis=1)
        off = ~(np.abs(sums - 1.0) <= WEIGHT_SUM_TOLERANCE)
        if off.any():
            worst = int(np.nanargmax(np.where(np.isfinite(sums), np.abs(sums - 1.0), np.inf)))
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{int(off.sum())} of {len(sums)} point(s) have weights not summing to 1 "
                    f"(point {worst}: sum {sums[worst]:.6g}; tolerance {WEIGHT_SUM_TOLERANCE:g})",
                )
            )
    return out


def rule_skin_joint_indices(ctx) -> list:
    """Joint indices are in range and the mesh's skel:joints exist in the skeleton.

    Indices refer to the mesh's own ``skel:joints`` when authored, else to the bound skeleton's
    joints; every ``skel:joints`` name must be a joint of the bound skeleton.
    """
    from pxr import UsdSkel

    from charanim_usd.usd.skinning import authored_joints

    out = []
    name = "skin-joint-indices"
    for prim in _skinned_prims(ctx):
        ji, _, _, _, _ = _influences(ctx, prim)
        if ji is None:
            continue
        where = str(prim.GetPath())
        api = UsdSkel.BindingAPI(prim)
        skel = api.GetInheritedSkeleton()
        skel_joints = authored_joints(skel) if skel else None
        mesh_joints = api.GetJointsAttr().Get() if api.GetJointsAttr().HasAuthoredValue() else None
        if mesh_joints is not None:
            mesh_joints = [str(j) for j in mesh_joints]
            if skel_joints is not None:
                known = set(skel_joints)
                missing = [j for j in mesh_joints if j not in known]
                if missing:
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"skel:joints names {len(missing)} joint(s) the skeleton {skel.GetPath()} "
                            f"does not have: {', '.join(missing[:3])}",
                        )
                    )
        order = mesh_joints if mesh_joints is not None else skel_joints
        if order is None:
            continue
        what = "skel:joints" if mesh_joints is not None else f"joints of {skel.GetPath()}"
        bad = np.flatnonzero((ji < 0) | (ji >= len(order)))
        if len(bad):
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{len(bad)} jointIndices out of range [0, {len(order)}) of the {what} "
                    f"(index {int(bad[0])}: {int(ji[bad[0]])})",
                )
            )
    return out


def rule_skel_joints(ctx) -> list:
    """Skeletons and animations are consistent.

    Skeleton: joints authored, unique, a valid topology (parents before children); one
    bindTransform (and restTransform where authored) per joint; bind transforms finite and
    invertible. SkelAnimation: translations, rotations and scales have one value per animation
    joint at every sample; the joints of an animation exist in each skeleton that uses it (none:
    error; some missing: warning, UsdSkel ignores them).
    """
    out = []
    skeleton_joints = {}
    out.extend(_skeleton_findings(ctx, skeleton_joints))
    out.extend(_animation_findings(ctx, skeleton_joints))
    return out


def _with_joints(ctx, schema):
    """The prims of ``schema`` (UsdSkel.Skeleton or UsdSkel.Animation) with their authored joints.

    Yields
    ------
    prim : pxr.Usd.Prim
    where : str
        Its path.
    joints : list of str
        Its ``joints`` (empty when not authored).
    """
    from charanim_usd.usd.skinning import authored_joints

    for prim in ctx.prims:
        if prim.IsA(schema):
            yield prim, str(prim.GetPath()), authored_joints(schema(prim))


def _skeleton_findings(ctx, skeleton_joints: dict) -> list:
    """``skel-joints`` on the Skeletons; fills ``skeleton_joints`` (Skeleton path -> joint names)."""
    from pxr import UsdSkel

    out = []
    name = "skel-joints"
    for prim, where, joints in _with_joints(ctx, UsdSkel.Skeleton):
        skeleton_joints[where] = joints
        if not joints:
            out.append(Finding(name, "error", where, "the Skeleton has no joints"))
            continue
        if len(set(joints)) != len(joints):
            dup = next(j for j in joints if joints.count(j) > 1)
            out.append(Finding(name, "error", where, f"joint '{dup}' is listed more than once"))
        else:
            valid, reason = UsdSkel.Topology(joints).Validate()
            if not valid:
                out.append(Finding(name, "error", where, f"invalid joint topology: {reason}"))
        for attr_name, required in (("bindTransforms", True), ("restTransforms", False)):
            attr = prim.GetAttribute(attr_name)
            value = attr.Get(ctx.earliest) if attr and attr.HasAuthoredValue() else None
            if value is None or len(value) == 0:
                if required:
                    out.append(Finding(name, "error", where, f"{attr_name} is not authored"))
                continue
            m = np.asarray(value, dtype=np.float64).reshape(-1, 4, 4)
            if len(m) != len(joints):
                out.append(
                    Finding(
                        name, "error", where, f"{attr_name} has {len(m)} matrices for {len(joints)} joints"
                    )
                )
                continue
            if attr_name == "bindTransforms":
                finite = np.isfinite(m).all(axis=(1, 2))
                det = np.where(finite, np.linalg.det(np.where(finite[:, None, None], m, 0.0)[:, :3, :3]), 0.0)
                scale = np.maximum(np.abs(m[:, :3, :3]).max(axis=(1, 2)), 1e-300) ** 3
                bad = np.flatnonzero(~finite | (np.abs(det) <= 1e-12 * scale))
                if len(bad):
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"{len(bad)} bindTransforms are not invertible (joint '{joints[bad[0]]}')",
                        )
                    )
    return out


def _animation_findings(ctx, skeleton_joints: dict) -> list:
    """``skel-joints`` on the SkelAnimations, against the skeletons that use them."""
    from pxr import UsdSkel

    out = []
    name = "skel-joints"
    for prim, where, joints in _with_joints(ctx, UsdSkel.Animation):
        anim = UsdSkel.Animation(prim)
        for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
            if not attr.HasAuthoredValue():
                continue
            times = attr.GetTimeSamples() or [None]
            for t in times:
                value = attr.Get() if t is None else attr.Get(t)
                if value is not None and len(value) != len(joints):
                    when = "default" if t is None else f"time {t:g}"
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"{attr.GetName()} at {when} has {len(value)} values for {len(joints)} joints",
                        )
                    )
                    break
        for skel_path, skel_joints in skeleton_joints.items():
            skel_prim = ctx.stage.GetPrimAtPath(skel_path)
            rel = UsdSkel.BindingAPI(skel_prim).GetAnimationSourceRel()
            targets = rel.GetForwardedTargets() if rel else []
            if prim.GetPath() not in targets:
                continue
            known = set(skel_joints)
            missing = [j for j in joints if j not in known]
            if missing and len(missing) == len(joints):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"none of the animation's {len(joints)} joints is a joint of {skel_path}",
                    )
                )
            elif missing:
                out.append(
                    Finding(
                        name,
                        "warning",
                        where,
                        f"{len(missing)} animation joint(s) are not joints of {skel_path} and are "
                        f"ignored: {', '.join(missing[:3])}",
                    )
                )
    return out


def rule_lbs_vs_usdskel(ctx) -> list:
    """charanim's reference linear blend skinning agrees with UsdSkel on sampled frames.

    ``verify_stage(stage, frames=N)`` skins every skinned mesh both ways at N frames spread over the
    time range; a largest deviation above the tolerance (1e-5 of the character's height) is an
    error, so is a mesh UsdSkel cannot skin or data the reference cannot read.
    """
    from charanim_usd.checks.verify import verify_stage
    from charanim_usd.usd.skinning import has_skinned_mesh

    name = "lbs-vs-usdskel"
    if not has_skinned_mesh(ctx.prims):
        return []
    try:
        report = verify_stage(ctx.stage, frames=ctx.frames, tolerance=ctx.tolerance)
    except CharanimError as exc:
        return [Finding(name, "error", "/", f"skinning cannot be evaluated: {exc}")]
    out = []
    for m in report.meshes:
        if not m.max_relative <= ctx.tolerance:
            out.append(
                Finding(
                    name,
                    "error",
                    m.mesh,
                    f"our LBS and UsdSkel differ by {m.max_relative:.3g} of the height at time "
                    f"{m.worst_time} (point {m.worst_point}); tolerance {ctx.tolerance:g}",
                )
            )
    for f in report.failures:
        out.append(Finding(name, "error", f["path"], f"at time {f['time']}: {f['reason']}"))
    for s in report.skipped:
        out.append(Finding(name, "info", s["path"], f"not compared: {s['reason']}"))
    return out


RULES = [
    Rule("skin-influences", rule_skin_influences),
    Rule("skin-weights", rule_skin_weights),
    Rule("skin-joint-indices", rule_skin_joint_indices),
    Rule("skel-joints", rule_skel_joints),
    Rule("lbs-vs-usdskel", rule_lbs_vs_usdskel),
]
