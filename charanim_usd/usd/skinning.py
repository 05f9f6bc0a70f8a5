"""The one reader of UsdSkel skeletons and skinning: every SkelRoot of a stage as plain arrays.

This is the only module that runs UsdSkel's skeleton and skinning queries (``UsdSkel.Cache``,
``Populate``, ``ComputeSkelBindings``, ``GetSkelQuery``, ``GetSkinningQuery``,
``ComputeJointInfluences``, ``ComputeSkinningTransforms``, ``ComputeSkinnedPoints``). The template
reader (:mod:`charanim_usd.usd.template`), ``verify``, ``validate``, ``info`` and the preview build on
its results, so all of them see the same skeletons, influences and rest data.

For every SkelRoot (``UsdSkel.Cache`` + ``ComputeSkelBindings``), each bound Skeleton gives a
:class:`SkeletonData`: joints, parents, bind and rest transforms, the skeleton's local-to-world
transform, its animation source (``UsdSkel.AnimQuery``, whose joint order may differ from the
skeleton's: :class:`AnimationData` maps it), and its skinned meshes (:class:`SkinnedMeshData`: a
mesh's own ``skel:joints`` subset is resolved to skeleton indices, constant interpolation expanded to
every point). :meth:`SkeletonData.skel_transforms` then returns skeleton-space joint transforms at any
time codes, composed by :mod:`charanim_usd.anim.lbs` from the animation's raw components, so that
``lbs.LinearBlendSkinner`` evaluates the skinned points without pxr. These classes are defined in
:mod:`charanim_usd.usd.skel_data` and importable from here.

Besides the full read (:func:`read_skinning`, :func:`read_character`), the module gives the SkelRoot
search (:func:`find_skel_roots`, :func:`skel_root_prims`), the explanation of a SkelRoot that skins
nothing (:func:`diagnose_unbound`), a lenient overview of the bindings for summaries and validation
rules (:func:`skel_bindings`, :func:`bound_skeleton_joints`, :func:`has_skinned_mesh`), and UsdSkel's
own skinning as the reference charanim's skinning is checked against (:class:`UsdSkelEvaluator`).

Skin weights
------------
Weights are returned **as authored**, which is how UsdSkel uses them: ``SkinningQuery.
ComputeJointInfluences`` returns the authored ``primvars:skel:jointWeights`` unchanged and
``ComputeSkinnedPoints`` (``UsdSkelSkinPointsLBS``) blends with them without renormalizing (weights
``(2, 0.5)`` of one joint at rest scale the points by 2 and 0.5). A consumer that wants weights summing
to 1 per point normalizes explicitly with :func:`normalize_weights`.

Rest-data time
--------------
Static data (points, influences, geomBindTransform, bind and rest transforms, local-to-world
transforms) are read at :data:`REST_TIME`, ``Usd.TimeCode.EarliestTime()``. USD's value resolution at
``Usd.TimeCode.Default()`` considers default values only, so an attribute that has nothing but time
samples reads as empty there; at ``EarliestTime`` it resolves to its first time sample, and an
attribute with only a default value resolves to that default. (When both are authored the time
sample wins at ``EarliestTime``, as it does at any numeric time a renderer asks for.) A mesh whose
influences or geomBindTransform are time-sampled is flagged ``time_varying_binding``.

"Rigid" meshes. Two cases are distinguished:

- a *rigidly bound* mesh is a skinned mesh whose joint influences have ``constant`` interpolation
  (the same joints and weights for every point, UsdSkel's ``IsRigidlyDeformed``); it is skinned like
  any other (influences expanded to all points), and ``verify`` compares it with UsdSkel;
- an *unbound* mesh is a Mesh under the SkelRoot that UsdSkel does not skin (no ``skel:skeleton``
  binding or no valid joint influences): it follows its own xform (:class:`UnboundMeshData`).
  UsdSkel computes nothing for it, so ``verify`` lists it and compares nothing.
"""

from __future__ import annotations

import logging
import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, Vt

from charanim_usd.errors import TemplateError
from charanim_usd.limits import grant_memory
from charanim_usd.usd.skel_data import (
    AnimationData,
    BindingOverview,
    CharacterData,
    SkeletonData,
    SkinnedMeshData,
    StageSkinning,
    UnboundMeshData,
    time_code,
)
from charanim_usd.usd.stage import as_stage

__all__ = [
    "REST_TIME",
    "read_skinning",
    "read_character",
    "find_skel_roots",
    "skel_root_prims",
    "diagnose_unbound",
    "normalize_weights",
    "skel_bindings",
    "bound_skeleton_joints",
    "authored_joints",
    "has_skinned_mesh",
    "UsdSkelEvaluator",
    "StageSkinning",
    "CharacterData",
    "SkeletonData",
    "AnimationData",
    "SkinnedMeshData",
    "UnboundMeshData",
    "BindingOverview",
]

log = logging.getLogger(__name__)

REST_TIME = Usd.TimeCode.EarliestTime()
"""The time code static (rest) data are read at: see the module docstring."""

_EARLIEST = REST_TIME
_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)


def _matrices(value, what: str, expected: int, where: str) -> np.ndarray:
    arr = np.asarray(value if value is not None else [], dtype=np.float64).reshape(-1, 4, 4)
    if len(arr) != expected:
        raise TemplateError(f"{where}: {what} has {len(arr)} matrices, expected {expected} (one per joint)")
    return arr


def _read_skeleton(cache, skeleton, targets, file: str) -> SkeletonData:
    """One Skeleton with its animation and the skinning queries ``targets`` of its bound meshes."""
    prim = skeleton.GetPrim()
    where = f"{file}: {prim.GetPath()}"
    query = cache.GetSkelQuery(skeleton)
    if not query:
        raise TemplateError(
            f"{where}: UsdSkel cannot build a query for this Skeleton (invalid joints or topology)"
        )
    joints = [str(j) for j in query.GetJointOrder()]
    if not joints:
        raise TemplateError(f"{where}: the Skeleton has no joints")
    topology = query.GetTopology()
    parents = np.asarray(topology.GetParentIndices(), dtype=np.int64)
    bind = _matrices(skeleton.GetBindTransformsAttr().Get(_EARLIEST), "bindTransforms", len(joints), where)
    rest_value = skeleton.GetRestTransformsAttr().Get(_EARLIEST)
    rest = (
        None
        if rest_value is None or len(rest_value) == 0
        else _matrices(rest_value, "restTransforms", len(joints), where)
    )
    skel_to_world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(_EARLIEST))

    animation = None
    anim_query = query.GetAnimQuery()
    if anim_query:
        anim_joints = [str(j) for j in anim_query.GetJointOrder()]
        index = {j: i for i, j in enumerate(joints)}
        to_skel = np.array([index.get(j, -1) for j in anim_joints], dtype=np.int64)
        if anim_joints and not (to_skel >= 0).any():
            log.warning(
                "%s: animation %s shares no joint with the skeleton", where, anim_query.GetPrim().GetPath()
            )
        animation = AnimationData(
            path=str(anim_query.GetPrim().GetPath()),
            joints=anim_joints,
            to_skeleton=to_skel,
            time_samples=[float(t) for t in anim_query.GetJointTransformTimeSamples()],
            _query=anim_query,
            _stage=prim.GetStage(),
        )

    meshes = [_read_skinned_mesh(q, joints, file) for q in targets]
    return SkeletonData(
        path=str(prim.GetPath()),
        joints=joints,
        parents=parents,
        bind_transforms=bind,
        rest_transforms=rest,
        skel_to_world=skel_to_world,
        animation=animation,
        meshes=meshes,
        _prim=prim,
        _stage=prim.GetStage(),
    )


def _read_points(prim, where: str) -> np.ndarray:
    pb = UsdGeom.PointBased(prim)
    value = pb.GetPointsAttr().Get(_EARLIEST) if pb else None
    if value is None or len(value) == 0:
        raise TemplateError(f"{where}: the mesh has no points")
    return np.asarray(value, dtype=np.float64).reshape(-1, 3)


def _check_joint_indices(idx: np.ndarray, count: int, what: str, where: str) -> None:
    """Raise when an influence index is outside ``[0, count)``; ``what`` names the joint list."""
    bad = (idx < 0) | (idx >= count)
    if bad.any():
        p, i = np.argwhere(bad)[0]
        raise TemplateError(f"{where}: jointIndices value {idx[p, i]} is out of range for {count} {what}")


def _influences(query, n: int, where: str):
    """(indices (n, k), weights (n, k), rigid) of a skinning query, constant interpolation expanded."""
    result = query.ComputeJointInfluences(_EARLIEST)
    if not result:
        raise TemplateError(
            f"{where}: joint influences cannot be read (sizes of jointIndices/jointWeights disagree?)"
        )
    indices, weights = result
    k = int(query.GetNumInfluencesPerComponent())
    idx = np.asarray(indices, dtype=np.int64)
    wts = np.asarray(weights, dtype=np.float64)
    rigid = bool(query.IsRigidlyDeformed())
    if idx.size != wts.size or k <= 0 or idx.size % k:
        raise TemplateError(
            f"{where}: {idx.size} joint indices and {wts.size} weights for {k} influences per point"
        )
    if rigid:
        if idx.size != k:
            raise TemplateError(
                f"{where}: constant joint influences must have exactly {k} values, got {idx.size}"
            )
        return np.tile(idx, (n, 1)), np.tile(wts, (n, 1)), rigid
    if idx.size != n * k:
        raise TemplateError(f"{where}: {idx.size} joint indices for {n} points x {k} influences per point")
    return idx.reshape(n, k), wts.reshape(n, k), rigid


def _read_skinned_mesh(query, skel_joints: list, file: str) -> SkinnedMeshData:
    prim = query.GetPrim()
    where = f"{file}: {prim.GetPath()}"
    points = _read_points(prim, where)
    idx, wts, rigid = _influences(query, len(points), where)
    order = query.GetJointOrder()
    mesh_joints = None if order is None else [str(j) for j in order]
    if mesh_joints is not None:
        index = {j: i for i, j in enumerate(skel_joints)}
        missing = [j for j in mesh_joints if j not in index]
        if missing:
            raise TemplateError(
                f"{where}: skel:joints names joint '{missing[0]}' that the skeleton does not have"
            )
        to_skel = np.array([index[j] for j in mesh_joints], dtype=np.int64)
        _check_joint_indices(idx, len(to_skel), "skel:joints", where)
        idx = to_skel[idx]
    else:
        _check_joint_indices(idx, len(skel_joints), "joints", where)

    geom_bind = np.array(query.GetGeomBindTransform(_EARLIEST))
    # (SkinningQuery.GetTimeSamples throws on a mesh without geomBindTransform: ask the attributes)
    api = UsdSkel.BindingAPI(prim)
    time_varying = any(
        attr and attr.HasAuthoredValue() and attr.ValueMightBeTimeVarying()
        for attr in (api.GetJointIndicesAttr(), api.GetJointWeightsAttr(), api.GetGeomBindTransformAttr())
    )
    return SkinnedMeshData(
        path=str(prim.GetPath()),
        points=points,
        joint_indices=idx,
        joint_weights=wts,
        geom_bind=geom_bind,
        interpolation=str(query.GetInterpolation()),
        rigid=rigid,
        skinning_method=str(query.GetSkinningMethod()),
        mesh_joints=mesh_joints,
        has_blend_shapes=bool(query.HasBlendShapes()),
        time_varying_binding=time_varying,
        type_name=str(prim.GetTypeName()),
    )


def skel_root_prims(stage) -> list:
    """Every SkelRoot prim of ``stage`` (instance proxies included), in traversal order."""
    return [p for p in stage.Traverse(_PREDICATE) if p.IsA(UsdSkel.Root)]


def find_skel_roots(stage, file: str, skel_root=None, *, what: str = "a template") -> list:
    """The SkelRoot prims to read: the one at ``skel_root`` when given, else all of the stage's.

    Parameters
    ----------
    stage : pxr.Usd.Stage
    file : str
        Names the stage in messages.
    skel_root : str, optional
        Prim path of one SkelRoot.
    what : str
        What needs the SkelRoot, for the message when there is none.

    Returns
    -------
    list of pxr.Usd.Prim
        At least one.

    Raises
    ------
    TemplateError
        ``skel_root`` is not a SkelRoot prim, or the stage has no SkelRoot.
    """
    if skel_root:
        prim = stage.GetPrimAtPath(str(skel_root))
        if not prim or not prim.IsValid():
            raise TemplateError(f"{file}: no prim at {skel_root}")
        if not prim.IsA(UsdSkel.Root):
            raise TemplateError(
                f"{file}: {skel_root} is a {prim.GetTypeName() or 'typeless prim'}, not a SkelRoot"
            )
        return [prim]
    roots = skel_root_prims(stage)
    if not roots:
        raise TemplateError(
            f"{file}: no SkelRoot in this stage; {what} needs a UsdSkel SkelRoot holding a Skeleton and "
            "skinned meshes"
        )
    return roots


def diagnose_unbound(stage, file: str, root) -> str:
    """Explain why a SkelRoot resolves no skinning.

    Parameters
    ----------
    stage : pxr.Usd.Stage
    file : str
        Names the stage in the message.
    root : pxr.Usd.Prim
        The SkelRoot.

    Returns
    -------
    str
        A message naming the file and the prim at fault, with the fix when there is a common one.
    """
    meshes = [p for p in Usd.PrimRange(root, _PREDICATE) if p.IsA(UsdGeom.Mesh)]
    skels = [p for p in Usd.PrimRange(root, _PREDICATE) if p.IsA(UsdSkel.Skeleton)]
    for mesh in meshes:
        has_primvars = mesh.HasAttribute("primvars:skel:jointIndices")
        if has_primvars and not mesh.HasAPI(UsdSkel.BindingAPI):
            return (
                f"{file}: {mesh.GetPath()} has skinning primvars (primvars:skel:jointIndices) but no "
                f"SkelBindingAPI, so UsdSkel ignores them (a legacy asset). Fix: apply the API to the "
                f"mesh and to the prim holding skel:skeleton, e.g. add 'prepend apiSchemas = "
                f'["SkelBindingAPI"]\' in the .usda or call UsdSkel.BindingAPI.Apply(prim)'
            )
    if not skels:
        return f"{file}: {root.GetPath()} holds no Skeleton"
    for skel in skels:
        joints = UsdSkel.Skeleton(skel).GetJointsAttr().Get()
        if not joints:
            return f"{file}: {skel.GetPath()}: the Skeleton has no joints"
    if not meshes:
        return f"{file}: {root.GetPath()} holds no Mesh to skin"
    return (
        f"{file}: {root.GetPath()}: no mesh is bound to a skeleton (a skinned mesh needs SkelBindingAPI "
        f"with primvars:skel:jointIndices and primvars:skel:jointWeights, and skel:skeleton on it or an ancestor)"
    )


def _unbound_mesh(prim, reason: str) -> UnboundMeshData:
    points = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(_EARLIEST) or [], dtype=np.float64).reshape(
        -1, 3
    )
    l2w = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(_EARLIEST))
    return UnboundMeshData(str(prim.GetPath()), points, l2w, reason)


def read_character(stage, root_prim, file: str) -> CharacterData:
    """Read one SkelRoot: its bound skeletons with their skinned meshes, and its unbound meshes.

    Parameters
    ----------
    stage : pxr.Usd.Stage
    root_prim : pxr.Usd.Prim
        A SkelRoot prim of ``stage``.
    file : str
        Names the stage in messages.

    Returns
    -------
    CharacterData

    Raises
    ------
    TemplateError
        UsdSkel cannot populate the SkelRoot, or a skeleton or skinned mesh is malformed.
    """
    root = UsdSkel.Root(root_prim)
    cache = UsdSkel.Cache()
    if not cache.Populate(root, _PREDICATE):
        raise TemplateError(f"{file}: {root_prim.GetPath()}: UsdSkel cannot populate this SkelRoot")
    skeletons = [
        _read_skeleton(cache, b.GetSkeleton(), b.GetSkinningTargets(), file)
        for b in cache.ComputeSkelBindings(root, _PREDICATE)
    ]
    # checked skeletons and meshes: the memory ceiling follows the work they are (limits.grant_memory)
    grant_memory(points=sum(len(m.points) for s in skeletons for m in s.meshes))
    skinned = {m.path for s in skeletons for m in s.meshes}
    bound = {s.path for s in skeletons}
    unbound, bare = [], []
    for prim in Usd.PrimRange(root_prim, _PREDICATE):
        if prim.IsA(UsdSkel.Skeleton) and str(prim.GetPath()) not in bound:
            try:  # a Skeleton that skins nothing is only drawn (preview); a broken one is left out
                bare.append(_read_skeleton(cache, UsdSkel.Skeleton(prim), [], file))
            except TemplateError as exc:
                log.debug("%s", exc)
        if prim.IsA(UsdGeom.Mesh) and str(prim.GetPath()) not in skinned:
            has_influences = bool(UsdSkel.BindingAPI(prim).GetJointIndicesAttr().HasAuthoredValue())
            reason = (
                (
                    "joint influences authored but not bound by UsdSkel (no SkelBindingAPI or "
                    "skel:skeleton, or invalid influences)"
                )
                if has_influences
                else "no skeleton binding"
            )
            unbound.append(_unbound_mesh(prim, reason))
    return CharacterData(str(root_prim.GetPath()), skeletons, unbound, bare)


def read_skinning(stage) -> StageSkinning:
    """Gather every SkelRoot's skeletons, animations and skinned meshes of a stage.

    Parameters
    ----------
    stage : str, os.PathLike or pxr.Usd.Stage

    Returns
    -------
    StageSkinning

    Raises
    ------
    StageReadError
        If the file cannot be opened as a stage.
    TemplateError
        If the stage has no SkelRoot, or a skeleton or skinned mesh is malformed (the message names
        the file and the prim).
    """
    stage, file = as_stage(stage)
    characters = [read_character(stage, root, file) for root in find_skel_roots(stage, file, what="skinning")]
    return StageSkinning(
        path=file,
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        start_time=float(stage.GetStartTimeCode()),
        end_time=float(stage.GetEndTimeCode()),
        has_time_range=bool(stage.HasAuthoredTimeCodeRange()),
        time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
        characters=characters,
        stage=stage,
    )


def normalize_weights(weights, where: str = "mesh") -> np.ndarray:
    """Skin weights rescaled to sum to 1 per point.

    UsdSkel skins with the weights as authored; a consumer that relies on a partition of unity
    (the fit) calls this explicitly.

    Parameters
    ----------
    weights : array_like, shape (n, k)
    where : str
        Names the mesh in the error message.

    Returns
    -------
    numpy.ndarray, shape (n, k), float64
        ``weights / weights.sum(axis=1)``.

    Raises
    ------
    TemplateError
        A point's weights sum to zero or less.
    """
    w = np.asarray(weights, dtype=np.float64)
    sums = w.sum(axis=1, keepdims=True)
    if np.any(sums <= 0):
        raise TemplateError(f"{where}: point {int(np.argmax(sums[:, 0] <= 0))} has all-zero skin weights")
    return w / sums


def authored_joints(schema) -> list:
    """The ``joints`` authored on a Skeleton or SkelAnimation, as a list of str (empty when none)."""
    return [str(j) for j in (schema.GetJointsAttr().Get() or [])]


def _resolve_bindings(root_prim):
    """UsdSkel's cache populated for a SkelRoot and the skeleton bindings it computes under it.

    Returns
    -------
    (pxr.UsdSkel.Cache, list of pxr.UsdSkel.Binding) or None
        None when UsdSkel cannot populate the SkelRoot.
    """
    root = UsdSkel.Root(root_prim)
    cache = UsdSkel.Cache()
    if not cache.Populate(root, _PREDICATE):
        return None
    return cache, cache.ComputeSkelBindings(root, _PREDICATE)


def skel_bindings(root_prim) -> list:
    """The skeleton bindings UsdSkel resolves under a SkelRoot, without validating anything.

    Parameters
    ----------
    root_prim : pxr.Usd.Prim
        A SkelRoot prim.

    Returns
    -------
    list of BindingOverview
        Empty when UsdSkel cannot populate the SkelRoot.
    """
    resolved = _resolve_bindings(root_prim)
    if resolved is None:
        return []
    cache, bindings = resolved
    out = []
    for binding in bindings:
        skel = binding.GetSkeleton()
        query = cache.GetSkelQuery(skel)
        anim_query = query.GetAnimQuery() if query else None
        out.append(
            BindingOverview(
                skeleton=str(skel.GetPrim().GetPath()),
                joints=authored_joints(skel),
                parents=list(query.GetTopology().GetParentIndices()) if query else [],
                animation_source=str(anim_query.GetPrim().GetPath()) if anim_query else None,
                targets=[
                    (
                        str(sq.GetPrim().GetPath()),
                        int(sq.GetNumInfluencesPerComponent()),
                        str(sq.GetInterpolation()),
                    )
                    for sq in binding.GetSkinningTargets()
                ],
            )
        )
    return out


def bound_skeleton_joints(root_prim) -> list:
    """Authored joint paths of the skeletons bound under a SkelRoot (a list of lists of str).

    When UsdSkel binds nothing, the joints of every Skeleton under the SkelRoot; none when UsdSkel
    cannot populate the SkelRoot.
    """
    resolved = _resolve_bindings(root_prim)
    if resolved is None:
        return []
    out = [authored_joints(b.GetSkeleton()) for b in resolved[1]]
    if not out:  # skeletons present but nothing bound
        for p in Usd.PrimRange(root_prim):
            if p.IsA(UsdSkel.Skeleton):
                out.append(authored_joints(UsdSkel.Skeleton(p)))
    return out


def has_skinned_mesh(prims) -> bool:
    """Whether any SkelRoot among ``prims`` has a prim UsdSkel skins."""
    for prim in prims:
        if prim.IsA(UsdSkel.Root):
            resolved = _resolve_bindings(prim)
            if resolved is not None and any(b.GetSkinningTargets() for b in resolved[1]):
                return True
    return False


class UsdSkelEvaluator:
    """UsdSkel's own skinning of one SkelRoot, as the stage composes it now.

    The reference that ``verify`` compares charanim's linear blend skinning with:
    ``SkeletonQuery.ComputeSkinningTransforms`` then ``SkinningQuery.ComputeSkinnedPoints`` on
    float32 points.

    Parameters
    ----------
    stage : pxr.Usd.Stage
    skel_root_path : str
        Prim path of the SkelRoot.
    """

    def __init__(self, stage, skel_root_path: str):
        self._stage = stage
        self._skinning_queries: dict = {}
        self._cache = UsdSkel.Cache()
        self._cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(skel_root_path)), _PREDICATE)

    def skinning_transforms(self, skeleton_path: str, times) -> list:
        """UsdSkel's skinning transforms of a skeleton at each of ``times`` (None where it fails).

        Returns
        -------
        list of pxr.Vt.Matrix4dArray or None
            One per time, each of J matrices (skeleton space, bind inverse applied).
        """
        query = self._cache.GetSkelQuery(UsdSkel.Skeleton(self._stage.GetPrimAtPath(skeleton_path)))
        return [query.ComputeSkinningTransforms(time_code(t)) for t in times]

    def skinned_points(self, mesh_path: str, points, transforms, time) -> np.ndarray | None:
        """Points skinned by UsdSkel at ``time``.

        Parameters
        ----------
        mesh_path : str
            Prim path of a skinned prim of this SkelRoot.
        points : array_like, shape (n, 3)
            Rest points as authored; skinned in float32, as UsdSkel stores points.
        transforms : pxr.Vt.Matrix4dArray
            From :meth:`skinning_transforms` at ``time``.
        time : float or pxr.Usd.TimeCode

        Returns
        -------
        numpy.ndarray, shape (n, 3), float64, or None
            Skeleton space; None when UsdSkel fails.
        """
        query = self._skinning_queries.get(mesh_path)
        if query is None:
            query = self._cache.GetSkinningQuery(self._stage.GetPrimAtPath(mesh_path))
            self._skinning_queries[mesh_path] = query
        pts = Vt.Vec3fArray.FromNumpy(np.asarray(points, dtype=np.float32))
        if transforms is None or not query.ComputeSkinnedPoints(transforms, pts, time_code(time)):
            return None
        return np.asarray(pts, dtype=np.float64)
