"""Read a UsdSkel-rigged template character into plain arrays.

Everything is resolved through UsdSkel's own queries (``UsdSkel.Cache``, ``SkeletonQuery``,
``SkinningQuery``), so what charanim sees is what any USD consumer skins.

Conventions
-----------
4x4 matrices follow USD's row-vector convention, as ``np.array(Gf.Matrix4d)`` gives them: a point
transforms as ``[x, y, z, 1] @ M`` and ``world_child = local_child @ world_parent``.

*Front view space* is where the fit works: x to the right of the picture, y up, z toward the viewer.
:attr:`Template.front` maps skeleton space to it.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import numpy as np

from charanim_usd.core.geometry import transform_points, triangulate
from charanim_usd.errors import TemplateError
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
        Points as authored (mesh-local, default time).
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
        Weights of those influences, non-negative, summing to 1 per point.
    geom_bind : ndarray, shape (4, 4)
        The mesh's geomBindTransform.
    interpolation : str
        The authored influence interpolation, ``"vertex"`` or ``"constant"``.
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

    @property
    def influences(self) -> int:
        """Influences per point (k)."""
        return int(self.joint_indices.shape[1])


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
        The Skeleton prim's local-to-world transform at the default time.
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


def _matrices(values) -> np.ndarray:
    if values is None or len(values) == 0:
        return np.zeros((0, 4, 4))
    return np.array([np.array(m) for m in values], dtype=np.float64).reshape(-1, 4, 4)


def _find_skel_roots(stage, file: str, skel_root):
    from pxr import Usd, UsdSkel

    if skel_root:
        prim = stage.GetPrimAtPath(str(skel_root))
        if not prim or not prim.IsValid():
            raise TemplateError(f"{file}: no prim at {skel_root}")
        if not prim.IsA(UsdSkel.Root):
            raise TemplateError(
                f"{file}: {skel_root} is a {prim.GetTypeName() or 'typeless prim'}, not a SkelRoot"
            )
        return [prim]
    roots = [p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Root)]
    if not roots:
        raise TemplateError(
            f"{file}: no SkelRoot in this stage; a template needs a UsdSkel SkelRoot holding a Skeleton and skinned meshes"
        )
    return roots


def diagnose_unbound(stage, file: str, root) -> str:
    """Explain why a SkelRoot resolves no skinning."""
    from pxr import Usd, UsdGeom, UsdSkel

    meshes = [p for p in Usd.PrimRange(root, Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Mesh)]
    skels = [p for p in Usd.PrimRange(root, Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Skeleton)]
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


def read_template(path, skel_root=None) -> Template:
    """Read a UsdSkel-rigged template into arrays.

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
        malformed influences. The message names the file and the prim.
    """
    from pxr import Usd, UsdGeom, UsdSkel

    file = os.fspath(path)
    stage = open_stage(path, "template")
    roots = _find_skel_roots(stage, file, skel_root)
    cache = UsdSkel.Cache()
    candidates = []
    problems = []
    for root in roots:
        cache.Populate(UsdSkel.Root(root), Usd.TraverseInstanceProxies())
        bindings = cache.ComputeSkelBindings(UsdSkel.Root(root), Usd.TraverseInstanceProxies())
        usable = [b for b in bindings if b.GetSkeleton() and len(b.GetSkinningTargets()) > 0]
        if usable:
            candidates.append((root, usable))
        else:
            problems.append(diagnose_unbound(stage, file, root))
    if not candidates:
        raise TemplateError(problems[0])
    if len(candidates) > 1:
        names = ", ".join(str(r.GetPath()) for r, _ in candidates)
        raise TemplateError(
            f"{file}: several SkelRoots with skinned meshes ({names}); choose one with --skel-root"
        )
    root, bindings = candidates[0]
    if len(bindings) > 1:
        log.warning(
            "%s: %s binds %d skeletons; reading %s",
            file,
            root.GetPath(),
            len(bindings),
            bindings[0].GetSkeleton().GetPrim().GetPath(),
        )
    binding = bindings[0]
    skeleton = binding.GetSkeleton()
    skel_path = str(skeleton.GetPrim().GetPath())
    skel_query = cache.GetSkelQuery(skeleton)
    if not skel_query:
        raise TemplateError(f"{file}: {skel_path}: UsdSkel cannot resolve this Skeleton")
    joints = [str(j) for j in skel_query.GetJointOrder()]
    if not joints:
        raise TemplateError(f"{file}: {skel_path}: the Skeleton has no joints")
    parents = np.array(skel_query.GetTopology().GetParentIndices(), dtype=np.int64)
    bind = _matrices(skeleton.GetBindTransformsAttr().Get())
    if bind.shape[0] != len(joints):
        raise TemplateError(f"{file}: {skel_path}: {bind.shape[0]} bindTransforms for {len(joints)} joints")
    rest = _matrices(skel_query.ComputeJointLocalTransforms(Usd.TimeCode.Default(), True))
    if rest.shape[0] != len(joints):
        rest = _local_from_world(bind, parents)
    xf_cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    skel_to_world = np.array(xf_cache.GetLocalToWorldTransform(skeleton.GetPrim()), dtype=np.float64)

    joint_index = {name: i for i, name in enumerate(joints)}
    meshes = []
    for sq in binding.GetSkinningTargets():
        prim = sq.GetPrim()
        where = f"{file}: {prim.GetPath()}"
        if not prim.IsA(UsdGeom.Mesh):
            log.info("%s: skipping skinned %s (not a Mesh)", where, prim.GetTypeName())
            continue
        mesh = UsdGeom.Mesh(prim)
        points = np.array(mesh.GetPointsAttr().Get(Usd.TimeCode.Default()) or [], dtype=np.float64).reshape(
            -1, 3
        )
        if len(points) == 0:
            raise TemplateError(f"{where}: the Mesh has no points")
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
        indices = np.array(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
        if counts.size == 0:
            raise TemplateError(f"{where}: the Mesh has no faces")
        if indices.size and (indices.min() < 0 or indices.max() >= len(points)):
            raise TemplateError(f"{where}: faceVertexIndices reach point {indices.max()} of {len(points)}")
        faces, face_map = triangulate(counts, indices, where)
        ji, jw = sq.ComputeJointInfluences(Usd.TimeCode.Default())
        k = sq.GetNumInfluencesPerComponent()
        ji = np.array(ji, dtype=np.int64)
        jw = np.array(jw, dtype=np.float64)
        if k < 1 or ji.size == 0 or ji.size != jw.size or ji.size % k:
            raise TemplateError(f"{where}: malformed skel:jointIndices / skel:jointWeights (elementSize {k})")
        ji = ji.reshape(-1, k)
        jw = jw.reshape(-1, k)
        interpolation = str(sq.GetInterpolation())
        if interpolation == "constant":
            ji = np.repeat(ji[:1], len(points), axis=0)
            jw = np.repeat(jw[:1], len(points), axis=0)
        elif ji.shape[0] != len(points):
            raise TemplateError(
                f"{where}: {ji.shape[0]} influence tuples for {len(points)} points (vertex interpolation)"
            )
        if not np.all(np.isfinite(jw)) or jw.min() < 0:
            raise TemplateError(f"{where}: skin weights must be finite and non-negative")
        mesh_joints = sq.GetJointOrder()
        if mesh_joints:
            names = [str(j) for j in mesh_joints]
            missing = [n for n in names if n not in joint_index]
            if missing:
                raise TemplateError(
                    f"{where}: skel:joints names joints the Skeleton lacks: {', '.join(missing[:5])}"
                )
            if ji.max() >= len(names) or ji.min() < 0:
                raise TemplateError(
                    f"{where}: joint index {ji.max()} past the mesh's {len(names)} skel:joints"
                )
            ji = np.array([joint_index[n] for n in names], dtype=np.int64)[ji]
        elif ji.max() >= len(joints) or ji.min() < 0:
            raise TemplateError(f"{where}: joint index {ji.max()} past the skeleton's {len(joints)} joints")
        sums = jw.sum(axis=1, keepdims=True)
        if np.any(sums <= 0):
            raise TemplateError(f"{where}: point {int(np.argmax(sums[:, 0] <= 0))} has all-zero skin weights")
        jw = jw / sums
        geom_bind = np.array(sq.GetGeomBindTransform(Usd.TimeCode.Default()), dtype=np.float64)
        points_bind = transform_points(points, geom_bind)
        meshes.append(
            SkinnedMesh(
                path=str(prim.GetPath()),
                points=points,
                points_bind=points_bind,
                faces=faces,
                face_map=face_map,
                face_vertex_counts=counts,
                face_vertex_indices=indices,
                joint_indices=ji,
                joint_weights=jw,
                geom_bind=geom_bind,
                interpolation=interpolation,
            )
        )
    if not meshes:
        raise TemplateError(f"{file}: {root.GetPath()}: no skinned Mesh under the SkelRoot")

    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    world_joints = bind[:, 3, :3] @ skel_to_world[:3, :3] + skel_to_world[3, :3]
    facing, facing_source = _facing([j.rsplit("/", 1)[-1] for j in joints], world_joints, up_axis)
    front = skel_to_world @ _world_to_front(up_axis, facing)
    return Template(
        path=file,
        skel_root_path=str(root.GetPath()),
        skeleton_path=skel_path,
        up_axis=up_axis,
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        joints=joints,
        joint_names=[j.rsplit("/", 1)[-1] for j in joints],
        parents=parents,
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
