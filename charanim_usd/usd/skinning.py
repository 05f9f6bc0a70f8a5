"""Read everything linear blend skinning needs from a UsdSkel stage, as plain arrays.

For every SkelRoot of a stage (``UsdSkel.Cache`` + ``ComputeSkelBindings``), each bound Skeleton
gives a :class:`SkeletonData`: joints, parents, bind and rest transforms, the skeleton's
local-to-world transform, its animation source (``UsdSkel.AnimQuery``, whose joint order may differ
from the skeleton's: :class:`AnimationData` maps it), and its skinned meshes
(:class:`SkinnedMeshData`: a mesh's own ``skel:joints`` subset is resolved to skeleton indices,
constant interpolation expanded to every point, weights kept as authored).
:meth:`SkeletonData.skel_transforms` then returns skeleton-space joint transforms at any time codes,
composed by :mod:`charanim_usd.anim.lbs` from the animation's raw components, so that
``lbs.LinearBlendSkinner`` evaluates the skinned points without pxr.

"Rigid" meshes. Two cases are distinguished:

- a *rigidly bound* mesh is a skinned mesh whose joint influences have ``constant`` interpolation
  (the same joints and weights for every point, UsdSkel's ``IsRigidlyDeformed``); it is skinned like
  any other (influences expanded to all points), and ``verify`` compares it with UsdSkel;
- an *unbound* mesh is a Mesh under the SkelRoot that UsdSkel does not skin (no ``skel:skeleton``
  binding or no valid joint influences): it follows its own xform (:class:`UnboundMeshData`).
  UsdSkel computes nothing for it, so ``verify`` lists it and compares nothing.

Static data (points, influences, geomBindTransform, bind/rest transforms) are read at
``Usd.TimeCode.EarliestTime()`` (the default value, else the first time sample); a mesh whose
influences or geomBindTransform are time-sampled is flagged ``time_varying_binding``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

from charanim_usd.anim import lbs
from charanim_usd.errors import TemplateError

__all__ = [
    "open_stage",
    "read_skinning",
    "StageSkinning",
    "CharacterData",
    "SkeletonData",
    "AnimationData",
    "SkinnedMeshData",
    "UnboundMeshData",
]

log = logging.getLogger("charanim_usd")

_EARLIEST = Usd.TimeCode.EarliestTime()


def open_stage(stage) -> tuple[Usd.Stage, str]:
    """Open ``stage`` (a path or an already open ``Usd.Stage``) and return it with its file name.

    Raises
    ------
    StageReadError
        If the file is missing or USD cannot open it (:func:`charanim_usd.usd.stage.open_stage`).
    """
    if isinstance(stage, Usd.Stage):
        layer = stage.GetRootLayer()
        return stage, (layer.realPath or layer.identifier)
    from charanim_usd.usd.stage import open_stage as open_file

    return open_file(stage), str(stage)


@dataclass
class AnimationData:
    """A SkelAnimation bound to a skeleton, with its joint order mapped to the skeleton's.

    Attributes
    ----------
    path : str
        Prim path of the SkelAnimation (it may live outside the SkelRoot).
    joints : list of str
        The animation's own joint order.
    to_skeleton : numpy.ndarray of int, shape (A,)
        Skeleton index of each animation joint, -1 where the skeleton has no such joint (ignored).
    time_samples : list of float
        Time codes at which joint transforms are sampled.
    """

    path: str
    joints: list
    to_skeleton: np.ndarray
    time_samples: list
    _query: object = field(default=None, repr=False, compare=False)
    _stage: object = field(default=None, repr=False, compare=False)  # keeps the stage (and prims) alive

    def components(self, time):
        """Translations (A,3), rotations (A,4) as (w, x, y, z), scales (A,3) at ``time``, float64.

        Raises
        ------
        TemplateError
            If a component is missing or its size is not the number of animation joints.
        """
        tc = time if isinstance(time, Usd.TimeCode) else Usd.TimeCode(float(time))
        prim = self._query.GetPrim()
        anim = UsdSkel.Animation(prim)
        n = len(self.joints)
        t = anim.GetTranslationsAttr().Get(tc)
        r = anim.GetRotationsAttr().Get(tc)
        s = anim.GetScalesAttr().Get(tc)
        arrays = []
        for name, value, width in (("translations", t, 3), ("rotations", r, 4), ("scales", s, 3)):
            a = np.asarray(value, dtype=np.float64).reshape(-1, width) if value is not None else None
            if a is None or len(a) != n:
                got = "nothing" if a is None else f"{len(a)} values"
                raise TemplateError(
                    f"{self.path}: '{name}' at time {tc} has {got}, expected {n} (one per joint)"
                )
            arrays.append(a)
        t, r, s = arrays
        return t, r[:, [3, 0, 1, 2]], s  # Vt.QuatfArray as numpy is (x, y, z, w)


@dataclass
class SkinnedMeshData:
    """One skinned mesh, its influences resolved to the skeleton's joint order.

    Attributes
    ----------
    path : str
    points : numpy.ndarray, shape (n, 3), float64
        Points as authored (mesh local space).
    joint_indices : numpy.ndarray of int, shape (n, k)
        Indices into the SKELETON's joint order (``skel:joints`` of the mesh resolved; constant
        interpolation expanded to every point).
    joint_weights : numpy.ndarray, shape (n, k), float64
        Weights as authored (UsdSkel does not renormalize them).
    geom_bind : numpy.ndarray, shape (4, 4)
        ``primvars:skel:geomBindTransform`` (identity when absent).
    interpolation : str
        ``'vertex'`` or ``'constant'``.
    rigid : bool
        True for constant interpolation (a rigidly bound mesh: one set of influences for all points).
    skinning_method : str
        ``skel:skinningMethod`` (``'classicLinear'`` or ``'dualQuaternion'``).
    mesh_joints : list of str or None
        The mesh's own ``skel:joints`` order when authored.
    has_blend_shapes : bool
    time_varying_binding : bool
        Influences or geomBindTransform are time-sampled (read at the earliest time here).
    """

    path: str
    points: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    geom_bind: np.ndarray
    interpolation: str
    rigid: bool
    skinning_method: str
    mesh_joints: list | None
    has_blend_shapes: bool
    time_varying_binding: bool

    @property
    def points_bind(self) -> np.ndarray:
        """(n, 3) rest points in skeleton space: ``[points, 1] @ geom_bind``."""
        return self.points @ self.geom_bind[:3, :3] + self.geom_bind[3, :3]


@dataclass
class UnboundMeshData:
    """A Mesh under a SkelRoot that UsdSkel does not skin: it follows its own transform.

    Attributes
    ----------
    path : str
    points : numpy.ndarray, shape (n, 3), float64 (local space)
    local_to_world : numpy.ndarray, shape (4, 4), at the earliest time
    reason : str
        Why it is not skinned (e.g. "no skeleton binding", "invalid joint influences").
    """

    path: str
    points: np.ndarray
    local_to_world: np.ndarray
    reason: str


@dataclass
class SkeletonData:
    """A bound Skeleton, its animation and the meshes it skins.

    Attributes
    ----------
    path : str
    joints : list of str
        UsdSkel joint paths, skeleton order.
    parents : numpy.ndarray of int, shape (J,)
        -1 for roots.
    bind_transforms : numpy.ndarray, shape (J, 4, 4)
        Skeleton space.
    rest_transforms : numpy.ndarray, shape (J, 4, 4), or None when not authored
        Joint local space.
    skel_to_world : numpy.ndarray, shape (4, 4)
        The Skeleton prim's local-to-world transform at the earliest time.
    animation : AnimationData or None
    meshes : list of SkinnedMeshData
    """

    path: str
    joints: list
    parents: np.ndarray
    bind_transforms: np.ndarray
    rest_transforms: np.ndarray | None
    skel_to_world: np.ndarray
    animation: AnimationData | None
    meshes: list
    _prim: object = field(default=None, repr=False, compare=False)
    _stage: object = field(default=None, repr=False, compare=False)  # keeps the stage (and prims) alive

    @property
    def joint_names(self) -> list:
        """Last path token of each joint."""
        return [j.rsplit("/", 1)[-1] for j in self.joints]

    def local_transforms(self, times) -> np.ndarray:
        """Joint local transforms (F, J, 4, 4) at ``times`` (sequence of time codes or ``Usd.TimeCode``).

        Animated joints take the animation's components (mapped by joint name); the others take
        the rest transforms; without an animation every joint is at rest.

        Raises
        ------
        TemplateError
            If a joint needs a rest transform that is not authored, or the animation is malformed.
        """
        times = list(times)
        n_joints = len(self.joints)
        out = np.empty((len(times), n_joints, 4, 4))
        animated = np.zeros(n_joints, dtype=bool)
        if self.animation is not None:
            keep = self.animation.to_skeleton >= 0
            animated[self.animation.to_skeleton[keep]] = True
        if not animated.all():
            if self.rest_transforms is None:
                missing = self.joints[int(np.flatnonzero(~animated)[0])]
                raise TemplateError(
                    f"{self.path}: joint '{missing}' is not animated and the skeleton has no restTransforms"
                )
            out[:] = self.rest_transforms
        if self.animation is not None:
            keep = self.animation.to_skeleton >= 0
            dst = self.animation.to_skeleton[keep]
            for f, time in enumerate(times):
                t, r, s = self.animation.components(time)
                out[f, dst] = lbs.make_transforms(t[keep], r[keep], s[keep])
        return out

    def skel_transforms(self, times) -> np.ndarray:
        """Skeleton-space joint transforms (F, J, 4, 4) at ``times`` (see :meth:`local_transforms`)."""
        return lbs.local_to_skel(self.local_transforms(times), self.parents)

    def skel_to_world_at(self, times) -> np.ndarray:
        """The skeleton's local-to-world transform (F, 4, 4) at ``times``."""
        xf = UsdGeom.Xformable(self._prim)
        return np.array(
            [
                np.array(
                    xf.ComputeLocalToWorldTransform(
                        t if isinstance(t, Usd.TimeCode) else Usd.TimeCode(float(t))
                    )
                )
                for t in times
            ]
        ).reshape(-1, 4, 4)


@dataclass
class CharacterData:
    """One SkelRoot: its skeletons (with their meshes) and the meshes UsdSkel does not skin."""

    path: str
    skeletons: list
    unbound_meshes: list


@dataclass
class StageSkinning:
    """Everything skinning needs from one stage.

    Attributes
    ----------
    path : str
    up_axis : str ('Y' or 'Z')
    meters_per_unit : float
    start_time, end_time : float
        The stage's time code range (0, 0 when not authored).
    has_time_range : bool
        Whether the stage authors startTimeCode/endTimeCode.
    time_codes_per_second : float
    characters : list of CharacterData
    """

    path: str
    up_axis: str
    meters_per_unit: float
    start_time: float
    end_time: float
    has_time_range: bool
    time_codes_per_second: float
    characters: list
    stage: object = field(default=None, repr=False, compare=False)

    @property
    def skeletons(self) -> list:
        """Every SkeletonData of every character."""
        return [s for c in self.characters for s in c.skeletons]

    def animation_times(self) -> list:
        """Sorted union of the joint-transform time samples of every bound animation."""
        times = set()
        for skel in self.skeletons:
            if skel.animation is not None:
                times.update(skel.animation.time_samples)
        return sorted(times)


def _matrices(value, what: str, expected: int, where: str) -> np.ndarray:
    arr = np.asarray(value if value is not None else [], dtype=np.float64).reshape(-1, 4, 4)
    if len(arr) != expected:
        raise TemplateError(f"{where}: {what} has {len(arr)} matrices, expected {expected} (one per joint)")
    return arr


def _read_skeleton(cache, binding, file: str) -> SkeletonData:
    skeleton = binding.GetSkeleton()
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

    meshes = [_read_skinned_mesh(q, joints, file) for q in binding.GetSkinningTargets()]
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


def _read_skinned_mesh(query, skel_joints: list, file: str) -> SkinnedMeshData:
    prim = query.GetPrim()
    where = f"{file}: {prim.GetPath()}"
    points = _read_points(prim, where)
    n = len(points)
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
        idx = np.tile(idx, (n, 1))
        wts = np.tile(wts, (n, 1))
    else:
        if idx.size != n * k:
            raise TemplateError(
                f"{where}: {idx.size} joint indices for {n} points x {k} influences per point"
            )
        idx = idx.reshape(n, k)
        wts = wts.reshape(n, k)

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
        bad = (idx < 0) | (idx >= len(to_skel))
        if bad.any():
            p, i = np.argwhere(bad)[0]
            raise TemplateError(
                f"{where}: jointIndices value {idx[p, i]} is out of range for {len(to_skel)} skel:joints"
            )
        idx = to_skel[idx]
    else:
        bad = (idx < 0) | (idx >= len(skel_joints))
        if bad.any():
            p, i = np.argwhere(bad)[0]
            raise TemplateError(
                f"{where}: jointIndices value {idx[p, i]} is out of range for {len(skel_joints)} joints"
            )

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
    )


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
    stage, file = open_stage(stage)
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    cache = UsdSkel.Cache()
    characters = []
    roots = [p for p in stage.Traverse(predicate) if p.IsA(UsdSkel.Root)]
    if not roots:
        raise TemplateError(f"{file}: no SkelRoot prim found")
    for root_prim in roots:
        root = UsdSkel.Root(root_prim)
        if not cache.Populate(root, predicate):
            raise TemplateError(f"{file}: {root_prim.GetPath()}: UsdSkel cannot populate this SkelRoot")
        bindings = cache.ComputeSkelBindings(root, predicate)
        skeletons = [_read_skeleton(cache, b, file) for b in bindings]
        skinned = {m.path for s in skeletons for m in s.meshes}
        unbound = []
        for prim in Usd.PrimRange(root_prim, predicate):
            if prim.IsA(UsdGeom.Mesh) and str(prim.GetPath()) not in skinned:
                binding = UsdSkel.BindingAPI(prim)
                has_influences = bool(binding.GetJointIndicesAttr().HasAuthoredValue())
                reason = (
                    (
                        "joint influences authored but not bound by UsdSkel (no SkelBindingAPI or "
                        "skel:skeleton, or invalid influences)"
                    )
                    if has_influences
                    else "no skeleton binding"
                )
                points = np.asarray(
                    UsdGeom.Mesh(prim).GetPointsAttr().Get(_EARLIEST) or [], dtype=np.float64
                ).reshape(-1, 3)
                l2w = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(_EARLIEST))
                unbound.append(UnboundMeshData(str(prim.GetPath()), points, l2w, reason))
        characters.append(CharacterData(str(root_prim.GetPath()), skeletons, unbound))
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
