"""The arrays the UsdSkel reader (:mod:`charanim_usd.usd.skinning`) returns.

:class:`StageSkinning` holds one :class:`CharacterData` per SkelRoot, each with its bound skeletons
(:class:`SkeletonData`, with their :class:`AnimationData` and :class:`SkinnedMeshData`) and the meshes
UsdSkel does not skin (:class:`UnboundMeshData`); :class:`BindingOverview` is the reader's lenient
summary of one binding. No UsdSkel query runs here: a skeleton's joint transforms at any time are
composed by :mod:`charanim_usd.anim.lbs` from the animation prim's authored components, and a
skeleton's local-to-world transform comes from ``UsdGeom``.

Static data in these classes were read at :data:`charanim_usd.usd.skinning.REST_TIME` (the earliest
time code) and skin weights are as authored, as UsdSkel skins with them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

from charanim_usd.anim import lbs
from charanim_usd.core.geometry import transform_points
from charanim_usd.errors import TemplateError

__all__ = [
    "time_code",
    "StageSkinning",
    "CharacterData",
    "SkeletonData",
    "AnimationData",
    "SkinnedMeshData",
    "UnboundMeshData",
    "BindingOverview",
]


def time_code(time) -> Usd.TimeCode:
    """``time`` (a number or a ``Usd.TimeCode``) as a ``Usd.TimeCode``."""
    return time if isinstance(time, Usd.TimeCode) else Usd.TimeCode(float(time))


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
        tc = time_code(time)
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
        Weights as authored: UsdSkel skins with them as they are (see :func:`normalize_weights`).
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
        Influences or geomBindTransform are time-sampled (read at the rest-data time here).
    type_name : str
        The prim's type (``'Mesh'`` for a mesh; other point-based prims can be skinned too).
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
    type_name: str = "Mesh"

    @property
    def points_bind(self) -> np.ndarray:
        """(n, 3) rest points in skeleton space: ``[points, 1] @ geom_bind``."""
        return transform_points(self.points, self.geom_bind)


@dataclass
class UnboundMeshData:
    """A Mesh under a SkelRoot that UsdSkel does not skin: it follows its own transform.

    Attributes
    ----------
    path : str
    points : numpy.ndarray, shape (n, 3), float64 (local space)
    local_to_world : numpy.ndarray, shape (4, 4), at the rest-data time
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
        The Skeleton prim's local-to-world transform at the rest-data time.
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
        return np.array([np.array(xf.ComputeLocalToWorldTransform(time_code(t))) for t in times]).reshape(
            -1, 4, 4
        )


@dataclass
class CharacterData:
    """One SkelRoot: its skeletons (with their meshes), the meshes UsdSkel does not skin, and the
    Skeletons that skin no mesh (``bare_skeletons``: a motion converted by ``bvh2usd``, a bare rig)."""

    path: str
    skeletons: list
    unbound_meshes: list
    bare_skeletons: list = field(default_factory=list)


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

    @property
    def bare_skeletons(self) -> list:
        """Every Skeleton of every character that skins no mesh (its ``meshes`` is empty)."""
        return [s for c in self.characters for s in c.bare_skeletons]

    def animation_times(self) -> list:
        """Sorted union of the joint-transform time samples of every bound animation."""
        times = set()
        for skel in self.skeletons:
            if skel.animation is not None:
                times.update(skel.animation.time_samples)
        return sorted(times)


@dataclass
class BindingOverview:
    """What UsdSkel binds under a SkelRoot, read leniently (nothing is checked): for summaries and rules.

    Attributes
    ----------
    skeleton : str
        Prim path of the bound Skeleton.
    joints : list of str
        The Skeleton's authored ``joints``.
    parents : list of int
        Parent index per joint from UsdSkel's topology; empty when UsdSkel cannot build a query.
    animation_source : str or None
        Prim path of the bound SkelAnimation.
    targets : list of tuple (str, int, str)
        The skinned prims: path, influences per point, interpolation.
    """

    skeleton: str
    joints: list
    parents: list
    animation_source: str | None
    targets: list
