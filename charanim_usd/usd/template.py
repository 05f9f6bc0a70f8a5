"""Read a UsdSkel-rigged template character into plain arrays.

The skeleton and skinning come from :mod:`charanim_usd.usd.skinning`, the one reader of UsdSkel's
queries, so the template the fit, the texture and the animation see is what ``verify`` and any USD
consumer skin: weights as authored, rest data read at :data:`~charanim_usd.usd.skinning.REST_TIME`
(the earliest time code). This module adds what a template needs on top: one SkelRoot and one
skeleton chosen, the mesh topology triangulated, the weights checked (finite, non-negative, not all
zero for a point), and the front view. A consumer that wants weights summing to 1 per point calls
:meth:`Template.normalized`.

Conventions
-----------
4x4 matrices follow USD's row-vector convention, as ``np.array(Gf.Matrix4d)`` gives them: a point
transforms as ``[x, y, z, 1] @ M`` and ``world_child = local_child @ world_parent``.

*Front view space* is where the fit works: x to the right of the picture, y up, z toward the viewer.
:attr:`Template.front` maps skeleton space to it.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass, field

import numpy as np

from charanim_usd.core.geometry import transform_points, triangulate
from charanim_usd.errors import TemplateError
from charanim_usd.usd.skinning import (
    REST_TIME,
    diagnose_unbound,
    find_skel_roots,
    normalize_weights,
    read_character,
)
from charanim_usd.usd.stage import open_stage

__all__ = ["SkinnedMesh", "Template", "read_template"]

log = logging.getLogger(__name__)


@dataclass
class SkinnedMesh:
    """One skinned mesh of a template, as arrays.

    Attributes
    ----------
    path : str
        Prim path of the mesh.
    points : ndarray, shape (n, 3)
        Points as authored (mesh-local, at the earliest time code).
    points_bind : ndarray, shape (n, 3)
        ``points @ geom_bind``: the rest shape in skeleton space, where UsdSkel skins it.
    faces : ndarray of int, shape (m, 3)
        Triangulated faces (fan triangulation of each authored polygon).
    face_map : ndarray of int, shape (m,)
        The authored face each triangle comes from.
    face_vertex_counts, face_vertex_indices : ndarray of int
        The authored topology, kept so a writer can write it back unchanged.
    joint_indices : ndarray of int, shape (n, k)
        Influences per point, as indices into the *skeleton's* joint order (the mesh's own
        ``skel:joints`` order resolved; constant interpolation expanded to every point).
    joint_weights : ndarray, shape (n, k)
        Weights of those influences as authored (how UsdSkel skins with them): finite, non-negative,
        not all zero for a point. They sum to 1 per point after :meth:`normalized`.
    geom_bind : ndarray, shape (4, 4)
        The mesh's geomBindTransform.
    interpolation : str
        The authored influence interpolation, ``"vertex"`` or ``"constant"``.
    weights_normalized : bool
        Whether ``joint_weights`` were rescaled to sum to 1 per point (:meth:`normalized`).
    outline_shell : bool
        Whether the mesh is an outline shell the texture step wrote (:mod:`charanim_usd.usd.outline`):
        a drawn line, not the character's surface.
    """

    path: str
    points: np.ndarray
    points_bind: np.ndarray
    faces: np.ndarray
    face_map: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    geom_bind: np.ndarray
    interpolation: str
    weights_normalized: bool = False
    outline_shell: bool = False

    @property
    def influences(self) -> int:
        """Influences per point (k)."""
        return int(self.joint_indices.shape[1])

    def normalized(self) -> SkinnedMesh:
        """This mesh with its weights rescaled to sum to 1 per point (itself when they already are).

        Raises
        ------
        TemplateError
            A point's weights are all zero.
        """
        if self.weights_normalized:
            return self
        return dataclasses.replace(
            self, joint_weights=normalize_weights(self.joint_weights, self.path), weights_normalized=True
        )


@dataclass
class Template:
    """A UsdSkel-rigged character: its skeleton and skinned meshes as arrays.

    Attributes
    ----------
    path : str
        The file it was read from.
    skel_root_path, skeleton_path : str
        Prim paths of the SkelRoot and the Skeleton.
    up_axis : str
        The stage's up axis, ``"Y"`` or ``"Z"``.
    meters_per_unit : float
        The stage's metersPerUnit.
    joints : list of str
        UsdSkel joint paths in skeleton order (J of them).
    joint_names : list of str
        The last token of each joint path.
    parents : ndarray of int, shape (J,)
        Parent index of each joint, -1 for a root.
    bind_transforms : ndarray, shape (J, 4, 4)
        Skeleton-space bind transforms.
    rest_transforms : ndarray, shape (J, 4, 4)
        Joint-local rest transforms.
    skel_to_world : ndarray, shape (4, 4)
        The Skeleton prim's local-to-world transform at the earliest time code.
    front : ndarray, shape (4, 4)
        Skeleton space to front view space (x right, y up, z toward the viewer).
    facing : str
        The world axis the character faces, e.g. ``"+Z"``, and how it was decided (``facing_source``).
    meshes : list of SkinnedMesh
    """

    path: str
    skel_root_path: str
    skeleton_path: str
    up_axis: str
    meters_per_unit: float
    joints: list
    joint_names: list
    parents: np.ndarray
    bind_transforms: np.ndarray
    rest_transforms: np.ndarray
    skel_to_world: np.ndarray
    front: np.ndarray
    facing: str
    facing_source: str
    meshes: list = field(default_factory=list)

    @property
    def joint_count(self) -> int:
        return len(self.joints)

    def normalized(self) -> Template:
        """This template with every mesh's weights summing to 1 per point (:meth:`SkinnedMesh.normalized`)."""
        return dataclasses.replace(self, meshes=[m.normalized() for m in self.meshes])

    def concatenated(self):
        """All meshes as one mesh in skeleton space.

        Returns
        -------
        points : ndarray, shape (N, 3)
            Every mesh's ``points_bind``, in mesh order.
        faces : ndarray of int, shape (M, 3)
            Triangles indexing ``points``.
        offsets : ndarray of int, shape (len(meshes) + 1,)
            Mesh i owns points ``offsets[i]:offsets[i + 1]``.
        """
        offsets = np.zeros(len(self.meshes) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum([len(m.points) for m in self.meshes])
        points = np.concatenate([m.points_bind for m in self.meshes]) if self.meshes else np.zeros((0, 3))
        faces = (
            np.concatenate([m.faces + offsets[i] for i, m in enumerate(self.meshes)])
            if self.meshes
            else np.zeros((0, 3), dtype=np.int64)
        )
        return points, faces, offsets

    @property
    def world_to_front(self) -> np.ndarray:
        """World space to front view space, shape (4, 4): ``inv(skel_to_world) @ front``."""
        return np.linalg.inv(self.skel_to_world) @ self.front

    def to_front(self, points: np.ndarray) -> np.ndarray:
        """Skeleton-space points (n, 3) to front view space (n, 3)."""
        return transform_points(points, self.front)

    def from_front(self, points: np.ndarray) -> np.ndarray:
        """Front-view points (n, 3) back to skeleton space (n, 3)."""
        return transform_points(points, np.linalg.inv(self.front))

    def joint_positions(self) -> np.ndarray:
        """Skeleton-space joint positions at bind time, shape (J, 3)."""
        return self.bind_transforms[:, 3, :3].copy()

    def height(self) -> float:
        """Extent of the rest shape along the front view's up axis (y), in stage units."""
        points, _, _ = self.concatenated()
        if len(points) == 0:
            return 0.0
        y = self.to_front(points)[:, 1]
        return float(y.max() - y.min())


def _facing(joint_names, world_joints: np.ndarray, up_axis: str):
    """Guess which world axis the character faces: from foot-to-toe directions, else the convention."""
    up = np.array([0.0, 1.0, 0.0]) if up_axis == "Y" else np.array([0.0, 0.0, 1.0])
    lower = [n.lower() for n in joint_names]
    vectors = []
    for i, name in enumerate(lower):
        if "toe" in name:
            # the toe's foot is its parent in practice; compare with the nearest 'foot'/'ankle' joint
            cand = [j for j, n in enumerate(lower) if ("foot" in n or "ankle" in n) and "toe" not in n]
            if cand:
                foot = min(cand, key=lambda j: np.linalg.norm(world_joints[j] - world_joints[i]))
                vectors.append(world_joints[i] - world_joints[foot])
    if vectors:
        v = np.mean(vectors, axis=0)
        v = v - up * (v @ up)
        if np.linalg.norm(v) > 1e-9:
            axis = int(np.argmax(np.abs(v)))
            sign = "+" if v[axis] > 0 else "-"
            return sign + "XYZ"[axis], "toes"
    return ("+Z", "convention (Y-up faces +Z)") if up_axis == "Y" else ("-Y", "convention (Z-up faces -Y)")


def _world_to_front(up_axis: str, facing: str) -> np.ndarray:
    """Rotation (4x4, row-vector) taking world space to front view space."""
    axes = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}
    up = axes[up_axis]
    toward = axes[facing[1]] * (1.0 if facing[0] == "+" else -1.0)
    right = np.cross(up, toward)  # x = y cross z
    m = np.eye(4)
    # row-vector: p_front = p_world @ R where columns of R are the front axes expressed in world
    m[:3, :3] = np.stack([right, up, toward], axis=1)
    return m


def _choose_skeleton(stage, file: str, skel_root):
    """The one SkelRoot with skinning (CharacterData) and its first skeleton that skins meshes.

    A SkelRoot the reader refuses is reported (a warning) and passed over, so a malformed second
    character does not hide a good one; when none is usable, the first problem is the error.
    """
    candidates = []
    problems = []
    refused = []
    for root in find_skel_roots(stage, file, skel_root):
        try:
            character = read_character(stage, root, file)
        except TemplateError as exc:  # another SkelRoot may still be the template
            problems.append(str(exc))
            refused.append(str(exc))
            continue
        usable = [s for s in character.skeletons if s.meshes]
        if usable:
            candidates.append((character, usable))
        else:
            problems.append(diagnose_unbound(stage, file, root))
    if not candidates:
        raise TemplateError(problems[0])
    for problem in refused:  # reported only when another SkelRoot is the template
        log.warning("%s", problem)
    if len(candidates) > 1:
        names = ", ".join(c.path for c, _ in candidates)
        raise TemplateError(
            f"{file}: several SkelRoots with skinned meshes ({names}); choose one with --skel-root"
        )
    character, skeletons = candidates[0]
    if len(skeletons) > 1:
        log.warning(
            "%s: %s binds %d skeletons; reading %s", file, character.path, len(skeletons), skeletons[0].path
        )
    return character, skeletons[0]


def _skinned_mesh(stage, data, file: str) -> SkinnedMesh:
    """A template mesh from the reader's SkinnedMeshData: topology triangulated, weights checked."""
    from pxr import UsdGeom

    where = f"{file}: {data.path}"
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(data.path))
    n = len(data.points)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(REST_TIME) or [], dtype=np.int64)
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(REST_TIME) or [], dtype=np.int64)
    if counts.size == 0:
        raise TemplateError(f"{where}: the Mesh has no faces")
    if indices.size and (indices.min() < 0 or indices.max() >= n):
        raise TemplateError(f"{where}: faceVertexIndices reach point {indices.max()} of {n}")
    bad = np.flatnonzero(~np.isfinite(data.points).all(axis=1))
    if len(bad):
        raise TemplateError(f"{where}: point {bad[0]} is not finite ({data.points[bad[0]]})")
    faces, face_map = triangulate(counts, indices, where)
    jw = data.joint_weights
    if not np.all(np.isfinite(jw)) or jw.min() < 0:
        raise TemplateError(f"{where}: skin weights must be finite and non-negative")
    if np.any(jw.sum(axis=1) <= 0):
        raise TemplateError(f"{where}: point {int(np.argmax(jw.sum(axis=1) <= 0))} has all-zero skin weights")
    from charanim_usd.usd.outline import is_outline_shell

    return SkinnedMesh(
        outline_shell=is_outline_shell(mesh.GetPrim()),
        path=data.path,
        points=data.points,
        points_bind=transform_points(data.points, data.geom_bind),
        faces=faces,
        face_map=face_map,
        face_vertex_counts=counts,
        face_vertex_indices=indices,
        joint_indices=data.joint_indices,
        joint_weights=jw,
        geom_bind=data.geom_bind,
        interpolation=data.interpolation,
    )


def check_stage_units(stage, file: str) -> None:
    """Refuse an up axis other than Y or Z and a metersPerUnit that is not a positive finite number.

    Raises
    ------
    TemplateError
    """
    from pxr import UsdGeom

    up = str(UsdGeom.GetStageUpAxis(stage))
    if up not in ("Y", "Z"):
        raise TemplateError(f"{file}: upAxis is {up[:20]!r}; charanim reads Y-up and Z-up stages")
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (np.isfinite(mpu) and mpu > 0):
        raise TemplateError(f"{file}: metersPerUnit is {mpu:g}; it must be a positive number")


def _check_numbers(file: str, skel, meshes) -> None:
    """Refuse NaN or infinite points, bind or rest transforms, and bind transforms that cannot be inverted.

    Raises
    ------
    TemplateError
        Naming the prim and the first bad joint or point.
    """
    for mesh in meshes:
        bad = np.flatnonzero(~np.isfinite(mesh.points).all(axis=1))
        if len(bad):
            raise TemplateError(f"{file}: {mesh.path}: point {bad[0]} is not finite ({mesh.points[bad[0]]})")
    for name, xf in (("bindTransforms", skel.bind_transforms), ("restTransforms", skel.rest_transforms)):
        if xf is None:
            continue
        bad = np.flatnonzero(~np.isfinite(xf.reshape(len(xf), -1)).all(axis=1))
        if len(bad):
            raise TemplateError(
                f"{file}: {skel.path}: {name} of joint {skel.joint_names[bad[0]]!r} is not finite"
            )
    lin = skel.bind_transforms[:, :3, :3]
    scale = np.abs(lin).reshape(len(lin), -1).max(axis=1)
    det = np.abs(np.linalg.det(lin)) if len(lin) else np.zeros(0)
    bad = np.flatnonzero(~(det > 1e-12 * np.maximum(scale, 1e-300) ** 3))
    if len(bad):
        raise TemplateError(
            f"{file}: {skel.path}: the bind transform of joint {skel.joint_names[bad[0]]!r} is singular "
            "(it cannot be inverted)"
        )


def read_template(path, skel_root=None) -> Template:
    """Read a UsdSkel-rigged template into arrays.

    The skeleton and the skinning come from :func:`charanim_usd.usd.skinning.read_character`:
    weights as authored, rest data at the earliest time code. Skinned prims that are not Meshes are
    skipped; a skeleton without authored restTransforms gets them from its bind transforms.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.usd``, ``.usda``, ``.usdc`` or ``.usdz`` file.
    skel_root : str, optional
        Prim path of the SkelRoot to read; by default the stage's only SkelRoot with skinning.

    Returns
    -------
    Template

    Raises
    ------
    StageReadError
        The file is missing or not USD.
    TemplateError
        No SkelRoot, several candidates, an empty skeleton or mesh, meshes without SkelBindingAPI,
        malformed influences, weights negative or all zero for a point. The message names the file
        and the prim.
    """
    from pxr import UsdGeom

    file = os.fspath(path)
    stage = open_stage(path, "template", sublayers=True)
    check_stage_units(stage, file)
    character, skel = _choose_skeleton(stage, file, skel_root)
    meshes = []
    for data in skel.meshes:
        if data.type_name != "Mesh":
            log.debug("%s: %s: skipping skinned %s (not a Mesh)", file, data.path, data.type_name)
            continue
        meshes.append(_skinned_mesh(stage, data, file))
    if not meshes:
        raise TemplateError(f"{file}: {character.path}: no skinned Mesh under the SkelRoot")
    bind = skel.bind_transforms
    _check_numbers(file, skel, meshes)
    rest = skel.rest_transforms if skel.rest_transforms is not None else _local_from_world(bind, skel.parents)
    skel_to_world = skel.skel_to_world
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    world_joints = transform_points(bind[:, 3, :3], skel_to_world)
    facing, facing_source = _facing(skel.joint_names, world_joints, up_axis)
    front = skel_to_world @ _world_to_front(up_axis, facing)
    return Template(
        path=file,
        skel_root_path=character.path,
        skeleton_path=skel.path,
        up_axis=up_axis,
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        joints=skel.joints,
        joint_names=skel.joint_names,
        parents=skel.parents,
        bind_transforms=bind,
        rest_transforms=rest,
        skel_to_world=skel_to_world,
        front=front,
        facing=facing,
        facing_source=facing_source,
        meshes=meshes,
    )


def _local_from_world(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Joint-local transforms (J, 4, 4) from skeleton-space ones: local_j = world_j @ inv(world_parent)."""
    local = world.copy()
    for j, p in enumerate(parents):
        if p >= 0:
            local[j] = world[j] @ np.linalg.inv(world[p])
    return local
