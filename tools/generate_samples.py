#!/usr/bin/env python
"""Generate the bundled sample stages of charanim_usd, deterministically.

Writes, next to this script (or into ``--out DIR``):

- ``template_humanoid.usda``: a UsdSkel-rigged humanoid template (Y-up, centimetres, T-pose, facing +Z),
  one closed manifold genus-0 triangle mesh built as a smooth signed-distance union of round cones and
  ellipsoids, polygonized with ``skimage.measure.marching_cubes``, decimated with pymeshlab and
  relaxed tangentially on the isosurface; a
  25-joint CMU/cgspeed skeleton; smooth 4-influence skin weights; xatlas UVs; vertex normals. A small
  text layer (stage metadata, prims, skeleton) that sublayers ``template_humanoid.usdc``, a crate file
  with the big arrays (points, topology, normals, UVs, skin weights).
- ``character.png``: an RGBA drawing (big head, wide body, short legs, arms out) whose alpha is its silhouette.
- ``walk.bvh``: two walk cycles on the same skeleton (cgspeed names, T-pose rest, centimetres).

Every run writes the same bytes: there is no randomness, no timestamp, and floats are rounded to fixed
decimals before they are written. Run it as ``python tools/generate_samples.py``.

Joint orientation convention (what DCCs such as Blender expect, whose bones follow their joint's local
+Y): each joint's local +Y points along its bone, toward its only child (a leaf: toward its end site;
Hips and Spine1, which have several children: up, +Y); local +Z is the character's forward axis (+Z)
made orthogonal to the bone, except for bones within 30 degrees of forward (foot to toe, toe), whose
+Z is the up axis made orthogonal to the bone; +X = Y x Z. The rest transforms are the local
transforms ``bind_j @ inv(bind_parent)`` (row-vector convention), so the skeleton's rest pose is its
bind pose: the T-pose of ``walk.bvh``, whose joints keep BVH's identity orientation (the retargeter
maps world directions, so the two orientations need not agree).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SAMPLES = Path(__file__).resolve().parent.parent / "sample_stages"

TEMPLATE_NAME = "template_humanoid.usda"
#: The template's big arrays (points, topology, normals, UVs, skin weights), sublayered by TEMPLATE_NAME.
TEMPLATE_DATA_NAME = "template_humanoid.usdc"
#: Arrays longer than this go to the crate file (NVIDIA's UsdAsciiPerformanceChecker flags > 64 in text).
CRATE_ARRAY_LIMIT = 64
NORMAL_DECIMALS = 5
IMAGE_NAME = "character.png"
BVH_NAME = "walk.bvh"

# Target size of the template mesh: a closed genus-0 triangle mesh has V = F / 2 + 2.
TARGET_FACES = 32000
GRID_SPACING = 0.6  # cm, marching-cubes voxel size
SKIN_SMOOTH_ITERATIONS = 40
MAX_INFLUENCES = 4
#: Decimation's planar-quadric weight (pymeshlab's default 0.001): higher keeps triangles rounder.
PLANAR_WEIGHT = 0.1
#: Tangential relaxation of the decimated body: iterations and step (fraction of the way to the centroid).
RELAX_ITERATIONS = 10
RELAX_STEP = 0.5

# ---------------------------------------------------------------------------------------------------
# Skeleton: (name, parent, position in skeleton space, cm). Depth-first CMU/cgspeed order, so the
# template's joint order is the order of the joints in walk.bvh. x = the character's left.
# ---------------------------------------------------------------------------------------------------


def _mirror(p):
    return (-p[0], p[1], p[2])


def _skeleton_table():
    """Return the joint table: list of (name, parent name or None, (x, y, z)) and end sites."""
    left_leg = [
        ("LHipJoint", "Hips", (0.0, 93.0, 0.0)),
        ("LeftUpLeg", "LHipJoint", (9.5, 89.0, 0.0)),
        ("LeftLeg", "LeftUpLeg", (11.0, 50.0, 0.5)),
        ("LeftFoot", "LeftLeg", (12.5, 9.0, -1.0)),
        ("LeftToeBase", "LeftFoot", (12.5, 3.5, 10.0)),
    ]
    left_arm = [
        ("LeftShoulder", "Spine1", (2.5, 139.0, -1.0)),
        ("LeftArm", "LeftShoulder", (16.0, 141.0, -1.0)),
        ("LeftForeArm", "LeftArm", (43.0, 141.0, -1.0)),
        ("LeftHand", "LeftForeArm", (66.0, 141.0, -1.0)),
    ]

    def right(rows):
        out = []
        for name, parent, p in rows:
            rname = name.replace("Left", "Right").replace("LHip", "RHip")
            rparent = parent.replace("Left", "Right").replace("LHip", "RHip")
            out.append((rname, rparent, _mirror(p)))
        return out

    table = [("Hips", None, (0.0, 93.0, 0.0))]
    table += left_leg + right(left_leg)
    table += [
        ("LowerBack", "Hips", (0.0, 93.0, 0.0)),
        ("Spine", "LowerBack", (0.0, 108.0, 0.0)),
        ("Spine1", "Spine", (0.0, 124.0, 0.0)),
        ("Neck", "Spine1", (0.0, 140.0, -1.0)),
        ("Neck1", "Neck", (0.0, 147.0, -0.5)),
        ("Head", "Neck1", (0.0, 154.0, 0.0)),
    ]
    table += left_arm + right(left_arm)
    end_sites = {
        "LeftToeBase": (12.5, 3.0, 17.0),
        "RightToeBase": (-12.5, 3.0, 17.0),
        "Head": (0.0, 171.0, 0.0),
        "LeftHand": (84.5, 141.0, -1.0),
        "RightHand": (-84.5, 141.0, -1.0),
    }
    return table, end_sites


@dataclass
class Skeleton:
    """The template skeleton as arrays.

    Attributes
    ----------
    names : list[str]
        Joint names, (J,).
    paths : list[str]
        UsdSkel joint paths such as ``Hips/LowerBack/Spine``, (J,).
    parents : numpy.ndarray
        (J,) int, -1 for the root.
    positions : numpy.ndarray
        (J, 3) float64 joint positions in skeleton space (cm).
    end_sites : dict[str, numpy.ndarray]
        Leaf joint name -> (3,) end-site position in skeleton space.
    """

    names: list
    paths: list
    parents: np.ndarray
    positions: np.ndarray
    end_sites: dict

    def index(self, name):
        return self.names.index(name)


def build_skeleton():
    """Build the 25-joint CMU-style skeleton.

    Returns
    -------
    Skeleton
    """
    table, ends = _skeleton_table()
    names = [row[0] for row in table]
    parents = np.array([-1 if row[1] is None else names.index(row[1]) for row in table], dtype=np.int64)
    paths = []
    for j, name in enumerate(names):
        p = parents[j]
        paths.append(name if p < 0 else paths[p] + "/" + name)
    positions = np.array([row[2] for row in table], dtype=np.float64)
    return Skeleton(
        names, paths, parents, positions, {k: np.array(v, dtype=np.float64) for k, v in ends.items()}
    )


# ---------------------------------------------------------------------------------------------------
# Body: smooth signed-distance union of primitives.
# ---------------------------------------------------------------------------------------------------


@dataclass
class Primitive:
    """One SDF primitive: a round cone (a, b, ra, rb) or an ellipsoid (centre, radii); ``joint`` owns it."""

    kind: str
    params: tuple
    joint: str
    blend: float

    def bbox(self):
        if self.kind == "cone":
            a, b, ra, rb = self.params
            r = max(ra, rb)
            lo = np.minimum(a, b) - r
            hi = np.maximum(a, b) + r
        else:
            c, radii = self.params
            lo = np.asarray(c) - radii
            hi = np.asarray(c) + radii
        return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)

    def sdf(self, p):
        """Approximate signed distance at points ``p`` (..., 3); negative inside."""
        if self.kind == "cone":
            a, b, ra, rb = self.params
            a = np.asarray(a, dtype=np.float64)
            b = np.asarray(b, dtype=np.float64)
            ab = b - a
            t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
            closest = a + t[..., None] * ab
            return np.linalg.norm(p - closest, axis=-1) - (ra + (rb - ra) * t)
        c, radii = self.params
        q = (p - np.asarray(c, dtype=np.float64)) / np.asarray(radii, dtype=np.float64)
        k0 = np.linalg.norm(q, axis=-1)
        k1 = np.linalg.norm(q / np.asarray(radii, dtype=np.float64), axis=-1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def _body_primitives():
    """The primitives of the body (left side mirrored to the right)."""
    prims = [
        Primitive("ell", ((0.0, 91.0, 0.0), (15.5, 12.0, 10.5)), "Hips", 6.0),
        Primitive("ell", ((0.0, 104.0, 0.5), (14.0, 14.0, 10.0)), "LowerBack", 6.0),
        Primitive("ell", ((0.0, 118.0, 0.5), (15.0, 13.5, 10.5)), "Spine", 6.0),
        Primitive("ell", ((0.0, 131.0, -0.5), (17.0, 11.5, 10.5)), "Spine1", 6.0),
        Primitive("cone", ((0.0, 140.0, -1.0), (0.0, 147.0, -0.5), 5.8, 5.2), "Neck", 2.0),
        Primitive("cone", ((0.0, 147.0, -0.5), (0.0, 153.0, 0.0), 5.2, 5.2), "Neck1", 2.0),
        Primitive("ell", ((0.0, 160.5, 0.5), (9.0, 10.5, 10.0)), "Head", 2.5),
        Primitive("ell", ((0.0, 158.5, 10.0), (1.5, 2.4, 2.0)), "Head", 1.0),  # nose: the face is +Z
    ]
    left = [
        Primitive("cone", ((3.0, 139.0, -1.0), (16.0, 140.0, -1.0), 6.0, 6.2), "LeftShoulder", 3.0),
        Primitive("cone", ((16.0, 141.0, -1.0), (43.0, 141.0, -1.0), 5.6, 4.2), "LeftArm", 2.0),
        Primitive("cone", ((43.0, 141.0, -1.0), (66.0, 141.0, -1.0), 4.1, 3.0), "LeftForeArm", 1.5),
        Primitive("ell", ((75.5, 140.8, -1.0), (9.0, 2.8, 5.2)), "LeftHand", 1.5),
        Primitive("cone", ((69.0, 140.6, 2.5), (74.0, 140.6, 8.5), 1.9, 1.6), "LeftHand", 1.0),  # thumb
        Primitive("cone", ((9.5, 89.0, 0.0), (11.0, 50.0, 0.5), 8.2, 5.5), "LeftUpLeg", 3.0),
        Primitive("cone", ((11.0, 50.0, 0.5), (12.5, 9.0, -1.0), 5.3, 3.6), "LeftLeg", 2.0),
        Primitive("ell", ((11.6, 37.0, -1.8), (4.8, 9.0, 5.0)), "LeftLeg", 2.0),  # calf
        Primitive("cone", ((12.5, 4.0, -3.0), (12.5, 3.6, 10.0), 4.0, 3.6), "LeftFoot", 2.0),
        Primitive("cone", ((12.5, 3.4, 10.0), (12.5, 3.0, 16.0), 3.5, 3.1), "LeftToeBase", 1.5),
    ]
    for prim in left:
        prims.append(prim)
    for prim in left:
        if prim.kind == "cone":
            a, b, ra, rb = prim.params
            params = (_mirror(a), _mirror(b), ra, rb)
        else:
            c, radii = prim.params
            params = (_mirror(c), radii)
        prims.append(Primitive(prim.kind, params, prim.joint.replace("Left", "Right"), prim.blend))
    return prims


def _smooth_min(a, b, k):
    """Polynomial smooth minimum (Quilez) of two distance fields with blend radius ``k``."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def body_sdf_grid(prims, spacing=GRID_SPACING):
    """Evaluate the smooth union of ``prims`` on a regular grid.

    Returns
    -------
    field : numpy.ndarray
        (nx, ny, nz) float64 signed distances (negative inside).
    origin : numpy.ndarray
        (3,) position of grid sample (0, 0, 0).
    """
    lo = np.min([p.bbox()[0] for p in prims], axis=0) - 3.0
    hi = np.max([p.bbox()[1] for p in prims], axis=0) + 3.0
    shape = np.ceil((hi - lo) / spacing).astype(int) + 1
    axes = [lo[i] + spacing * np.arange(shape[i]) for i in range(3)]
    field = np.full(tuple(shape), 1e3)
    for prim in prims:
        plo, phi = prim.bbox()
        margin = 1.5 * prim.blend + 2.0 * spacing
        i0 = np.maximum(np.floor((plo - margin - lo) / spacing).astype(int), 0)
        i1 = np.minimum(np.ceil((phi + margin - lo) / spacing).astype(int) + 1, shape)
        sub = np.stack(np.meshgrid(*[axes[i][i0[i] : i1[i]] for i in range(3)], indexing="ij"), axis=-1)
        block = (slice(i0[0], i1[0]), slice(i0[1], i1[1]), slice(i0[2], i1[2]))
        field[block] = _smooth_min(field[block], prim.sdf(sub), prim.blend)
    return field, lo


def _signed_volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def topology(v, f):
    """pymeshlab's topological measures plus the self-intersecting face count of a mesh.

    Parameters
    ----------
    v : numpy.ndarray
        (n, 3) float vertices.
    f : numpy.ndarray
        (m, 3) int triangles.

    Returns
    -------
    dict
        ``boundary_edges``, ``non_two_manifold_edges``, ``non_two_manifold_vertices``, ``genus``,
        ``connected_components_number``, ``is_mesh_two_manifold``, ``self_intersecting_faces``.
    """
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int32)))
    measures = ms.get_topological_measures()
    keys = (
        "boundary_edges",
        "non_two_manifold_edges",
        "non_two_manifold_vertices",
        "genus",
        "connected_components_number",
        "is_mesh_two_manifold",
    )
    out = {k: measures[k] for k in keys}
    ms.compute_selection_by_self_intersections_per_face()
    out["self_intersecting_faces"] = int(ms.current_mesh().selected_face_number())
    return out


def _sample_grid(grid, points, origin, spacing):
    from scipy.ndimage import map_coordinates

    return map_coordinates(grid, ((points - origin) / spacing).T, order=1, mode="nearest")


def project_to_isosurface(points, field, origin, spacing, iterations=1, grads=None):
    """Newton steps of ``points`` onto the zero level set of a gridded signed distance.

    ``p <- p - phi(p) grad(p) / |grad(p)|^2`` with ``phi`` and its central-difference gradient
    interpolated trilinearly (``scipy.ndimage.map_coordinates``, order 1).

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float64 positions.
    field : numpy.ndarray
        (X, Y, Z) float signed distance, sample ``[i, j, k]`` at ``origin + spacing * (i, j, k)``.
    origin : numpy.ndarray
        (3,) float position of sample ``[0, 0, 0]``.
    spacing : float
        Grid step.
    iterations : int
        Newton steps.
    grads : tuple of numpy.ndarray, optional
        ``np.gradient(field, spacing)``, computed when omitted.

    Returns
    -------
    numpy.ndarray
        (n, 3) float64 projected positions.
    """
    grads = np.gradient(field, spacing) if grads is None else grads
    for _ in range(iterations):
        phi = _sample_grid(field, points, origin, spacing)
        g = np.stack([_sample_grid(a, points, origin, spacing) for a in grads], axis=1)
        points = points - (phi / np.maximum(np.einsum("ij,ij->i", g, g), 1e-12))[:, None] * g
    return points


def tangential_relaxation(
    points, faces, field, origin, spacing, iterations=RELAX_ITERATIONS, step=RELAX_STEP
):
    """Even out a triangle mesh lying on an isosurface without changing its connectivity.

    Each iteration moves every vertex ``step`` of the way toward the area-weighted centroid of the
    triangles around it, projected onto the vertex's tangent plane (area-weighted normal), then takes
    one Newton step back onto the isosurface (:func:`project_to_isosurface`); three more steps at the
    end. The tangential smoothing of Botsch et al., "Polygon Mesh Processing" (2010), sec. 6.5.2,
    without the split/collapse/flip passes. Deterministic: numpy arithmetic in vertex/face order.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float64 vertices on (or near) the zero level set of ``field``.
    faces : numpy.ndarray
        (m, 3) int triangles, counter-clockwise seen from outside.
    field, origin, spacing
        See :func:`project_to_isosurface`.
    iterations : int
    step : float
        In (0, 1].

    Returns
    -------
    numpy.ndarray
        (n, 3) float64 relaxed vertices.
    """
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    grads = np.gradient(field, spacing)
    for _ in range(iterations):
        a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
        cross = np.cross(b - a, c - a)
        area = 0.5 * np.linalg.norm(cross, axis=1)
        weighted = (a + b + c) / 3.0 * area[:, None]
        acc = np.zeros_like(p)
        wsum = np.zeros(len(p))
        normal = np.zeros_like(p)
        for k in range(3):
            np.add.at(acc, f[:, k], weighted)
            np.add.at(wsum, f[:, k], area)
            np.add.at(normal, f[:, k], cross)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        delta = acc / wsum[:, None] - p
        delta -= np.einsum("ij,ij->i", delta, normal)[:, None] * normal
        p = project_to_isosurface(p + step * delta, field, origin, spacing, 1, grads)
    return project_to_isosurface(p, field, origin, spacing, 3, grads)


@dataclass
class Body:
    """The template body mesh.

    Attributes
    ----------
    points : numpy.ndarray
        (n, 3) float32, skeleton space, cm.
    faces : numpy.ndarray
        (m, 3) int32 counter-clockwise seen from outside.
    labels : numpy.ndarray
        (n,) int index into the skeleton of the joint that owns each vertex (its nearest primitive).
    topology : dict
        See :func:`topology`.
    ground : float
        The y that was moved to 0 (subtract it from the skeleton's y too).
    """

    points: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    topology: dict
    ground: float


def build_body(skeleton=None, target_faces=TARGET_FACES):
    """Polygonize and remesh the body.

    Smooth SDF union on a grid -> marching cubes -> pymeshlab quadric decimation to exactly
    ``target_faces`` -> duplicate removal -> :func:`tangential_relaxation` on the SDF's zero level
    set -> a topology check.

    Parameters
    ----------
    skeleton : Skeleton, optional
        Used to turn primitive owners into joint indices; :func:`build_skeleton` when omitted.
    target_faces : int
        Triangle count of the result (points = target_faces / 2 + 2 for a genus-0 mesh).

    Returns
    -------
    Body
        With the mesh moved so that its lowest point is on y = 0.

    Raises
    ------
    RuntimeError
        If the result is not one closed, two-manifold, genus-0 component.
    """
    import pymeshlab
    from skimage.measure import marching_cubes

    skeleton = build_skeleton() if skeleton is None else skeleton
    prims = _body_primitives()
    field, origin = body_sdf_grid(prims)
    verts, faces, _normals, _values = marching_cubes(field, level=0.0, spacing=(GRID_SPACING,) * 3)
    verts = verts.astype(np.float64) + origin
    faces = faces.astype(np.int32)
    if _signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(verts, faces))
    ms.meshing_remove_duplicate_vertices()
    # Quadric edge collapse straight to the budget, then tangential relaxation onto the SDF surface.
    # (pymeshlab's isotropic explicit remeshing gives other triangles in another Python environment
    # on the same machine, so the bytes would not be reproducible; the decimation is, and the
    # relaxation is plain numpy/scipy in vertex order.) A strong planar-quadric weight and the
    # highest quality threshold favour well-shaped triangles over the last 0.1 cm of accuracy, which
    # the relaxation's projection onto the isosurface gives back.
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=target_faces,
        preservetopology=True,
        preservenormal=True,
        qualitythr=1.0,
        optimalplacement=True,
        planarquadric=True,
        planarweight=PLANAR_WEIGHT,
    )
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_unreferenced_vertices()
    mesh = ms.current_mesh()
    points = mesh.vertex_matrix().astype(np.float64)
    tris = mesh.face_matrix().astype(np.int32)
    if _signed_volume(points, tris) < 0:
        tris = tris[:, ::-1].copy()
    points = tangential_relaxation(points, tris, field, origin, GRID_SPACING)

    ground = float(points[:, 1].min())
    points[:, 1] -= ground
    # Round to 1e-3 cm: shorter text, same bytes every run.
    points = np.round(points, 3).astype(np.float32)

    topo = topology(points, tris)
    bad = []
    if topo["boundary_edges"] != 0:
        bad.append(f"{topo['boundary_edges']} boundary edges")
    if topo["non_two_manifold_edges"] != 0 or topo["non_two_manifold_vertices"] != 0:
        bad.append("non-manifold elements")
    if topo["genus"] != 0:
        bad.append(f"genus {topo['genus']}")
    if topo["connected_components_number"] != 1:
        bad.append(f"{topo['connected_components_number']} components")
    if bad:
        raise RuntimeError("template body mesh is not a closed genus-0 manifold: " + ", ".join(bad))

    # Owner of each vertex: the joint of the primitive nearest to it (primitives live above the ground shift).
    p = points.astype(np.float64) + np.array([0.0, ground, 0.0])
    dists = np.stack([prim.sdf(p) for prim in prims], axis=1)
    joint_of_prim = np.array([skeleton.index(prim.joint) for prim in prims])
    return Body(points, tris, joint_of_prim[np.argmin(dists, axis=1)], topo, ground)


# ---------------------------------------------------------------------------------------------------
# Skin weights and UVs
# ---------------------------------------------------------------------------------------------------


def skin_weights(points, faces, labels, num_joints, iterations=SKIN_SMOOTH_ITERATIONS, k=MAX_INFLUENCES):
    """Smooth skin weights: one-hot owner labels diffused over the mesh, top ``k`` renormalized.

    Diffusion runs over mesh edges (``W <- (W + mean of neighbours' W) / 2``), so weights never jump
    across a gap between body parts that are close in space but not on the surface.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float (unused but for the count; kept for symmetry with other weighting schemes).
    faces : numpy.ndarray
        (m, 3) int triangles.
    labels : numpy.ndarray
        (n,) int owner joint of each vertex.
    num_joints : int
        J.
    iterations : int
        Diffusion steps.
    k : int
        Influences per point.

    Returns
    -------
    indices : numpy.ndarray
        (n, k) int32 joint indices, strongest first (unused slots: joint 0 with weight 0).
    weights : numpy.ndarray
        (n, k) float32, non-negative, each row sums to 1 (multiples of 1e-4).
    """
    import scipy.sparse as sp

    n = len(points)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    adj = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    adj.data[:] = 1.0
    deg = np.asarray(adj.sum(axis=1)).ravel()
    step = sp.diags(0.5 / deg) @ adj + sp.identity(n) * 0.5
    step = step.tocsr()
    w = np.zeros((n, num_joints))
    w[np.arange(n), labels] = 1.0
    for _ in range(iterations):
        w = step @ w
    order = np.argsort(-w, axis=1, kind="stable")[:, :k]
    top = np.take_along_axis(w, order, axis=1)
    top /= top.sum(axis=1, keepdims=True)
    # Integers in units of 1e-4 summing to exactly 10000; the strongest takes the rounding remainder.
    q = np.round(top * 10000.0).astype(np.int64)
    q[:, 0] += 10000 - q.sum(axis=1)
    order = np.where(q > 0, order, 0)
    return order.astype(np.int32), (q / 10000.0).astype(np.float32)


def uv_atlas(points, faces):
    """UV atlas with xatlas.

    Returns
    -------
    uvs : numpy.ndarray
        (u, 2) float32 in [0, 1], rounded to 1e-5.
    uv_indices : numpy.ndarray
        (m, 3) int32 index into ``uvs`` of each face corner (same face order as ``faces``).

    Raises
    ------
    RuntimeError
        If xatlas reordered the faces.
    """
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(
        np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(faces, dtype=np.uint32)
    )
    chart = xatlas.ChartOptions()
    pack = xatlas.PackOptions()
    pack.resolution = 1024
    pack.padding = 2
    atlas.generate(chart, pack)
    vmapping, indices, uvs = atlas[0]
    if not np.array_equal(vmapping[indices], faces):
        raise RuntimeError("xatlas changed the face order")
    return np.round(uvs, 5).astype(np.float32), indices.astype(np.int32)


# ---------------------------------------------------------------------------------------------------
# USD
# ---------------------------------------------------------------------------------------------------


def _translation(p):
    m = np.identity(4)
    m[3, :3] = p
    return m


#: Decimals of the bind and rest transforms as written: the same bytes whatever the BLAS/LAPACK build.
TRANSFORM_DECIMALS = 12
#: A bone within this angle of the forward axis (+Z) takes the up axis (+Y) as its roll reference.
ROLL_SWITCH_DEGREES = 30.0


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.sqrt((v * v).sum())


def bone_direction(skeleton, j):
    """Skeleton-space unit direction of joint ``j``'s bone.

    Toward its only child; a leaf toward its end site; a joint with several children (Hips, Spine1),
    or a child at the joint's own position, up the body (+Y).
    """
    children = np.flatnonzero(skeleton.parents == j)
    name = skeleton.names[j]
    if len(children) == 1:
        target = skeleton.positions[children[0]]
    elif len(children) == 0 and name in skeleton.end_sites:
        target = skeleton.end_sites[name]
    else:
        return np.array([0.0, 1.0, 0.0])
    d = np.asarray(target, dtype=np.float64) - skeleton.positions[j]
    if (d * d).sum() < 1e-12:
        return np.array([0.0, 1.0, 0.0])
    return _unit(d)


def joint_frame(direction):
    """The rotation (rows: the joint's local x, y, z in skeleton space) of a joint whose bone points
    along ``direction``.

    Local +Y is the bone; local +Z is the character's forward axis (+Z) made orthogonal to it, or, for
    a bone within ``ROLL_SWITCH_DEGREES`` of the forward axis (the feet), the up axis (+Y) made
    orthogonal to it; local +X = Y x Z (right-handed).
    """
    y = _unit(direction)
    ref = np.array([0.0, 0.0, 1.0])
    if abs(y @ ref) > np.cos(np.radians(ROLL_SWITCH_DEGREES)):
        ref = np.array([0.0, 1.0, 0.0])
    z = _unit(ref - (ref @ y) * y)
    x = np.cross(y, z)
    return np.stack([x, y, z])


def _compose(a, b):
    """``a @ b`` of 4x4 matrices by explicit products and sums (no BLAS: the same bits everywhere)."""
    return (a[:, :, None] * b[None, :, :]).sum(axis=1)


def _rigid_inverse(m):
    """Inverse of a rotation-and-translation 4x4 matrix (row-vector convention), formed exactly."""
    inv = np.identity(4)
    inv[:3, :3] = m[:3, :3].T
    inv[3, :3] = -(m[3, :3][:, None] * m[:3, :3].T).sum(axis=0)
    return inv


def bind_and_rest(skeleton):
    """Bind (skeleton space) and rest (local) transforms, row-vector convention.

    Returns
    -------
    bind : numpy.ndarray
        (J, 4, 4): rotation :func:`joint_frame` of :func:`bone_direction` (each joint's local +Y along
        its bone), translation = joint position.
    rest : numpy.ndarray
        (J, 4, 4): ``bind_j @ inv(bind_parent)`` (the root's rest is its bind); both are formed with
        explicit products (:func:`_compose`, :func:`_rigid_inverse`) and rounded to
        ``TRANSFORM_DECIMALS``, because the last bits of ``numpy.linalg.inv`` and of BLAS products
        depend on the build (one build wrote ``0.9999999999999999`` and ``6e-18`` where another wrote
        1 and 0, so the committed bytes were not reproducible).
    """
    positions = np.asarray(skeleton.positions, dtype=np.float64)
    bind = np.stack([_translation(p) for p in positions])
    for j in range(len(positions)):
        bind[j, :3, :3] = joint_frame(bone_direction(skeleton, j))
    bind = np.round(bind, TRANSFORM_DECIMALS) + 0.0  # + 0.0: no negative zeros in the text
    rest = bind.copy()
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            rest[j] = _compose(bind[j], _rigid_inverse(bind[p]))
    return bind, np.round(rest, TRANSFORM_DECIMALS) + 0.0


def vertex_normals(points, faces):
    """Area-weighted vertex normals, rounded to ``NORMAL_DECIMALS``.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float.
    faces : numpy.ndarray
        (m, 3) int, counter-clockwise seen from outside (right-handed).

    Returns
    -------
    numpy.ndarray
        (n, 3) float32 outward unit normals: the normalized sum of the unnormalized normals
        ``(b - a) x (c - a)`` of the triangles around each vertex.
    """
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    acc = np.zeros_like(p)
    for k in range(3):
        np.add.at(acc, f[:, k], face_n)
    acc /= np.linalg.norm(acc, axis=1, keepdims=True)
    return np.round(acc, NORMAL_DECIMALS).astype(np.float32)


def template_layer(skeleton, body, indices, weights, uvs, uv_indices):
    """Author the template stage in memory and return its root layer.

    Layout: ``/Humanoid`` (SkelRoot, default prim, kind component) with ``Skeleton`` and ``Body``
    (Mesh with SkelBindingAPI, skel:skeleton, joint indices/weights elementSize 4, geomBindTransform
    identity, faceVarying indexed ``primvars:st``, vertex ``normals``). Y-up, metersPerUnit 0.01.
    """
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdSkel, Vt

    layer = Sdf.Layer.CreateAnonymous("template.usda")  # held here: a stage's root layer is a weak handle
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    root = UsdSkel.Root.Define(stage, "/Humanoid")
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)

    bind, rest = bind_and_rest(skeleton)
    skel = UsdSkel.Skeleton.Define(stage, "/Humanoid/Skeleton")
    skel.CreateJointsAttr(Vt.TokenArray(skeleton.paths))
    skel.CreateJointNamesAttr(Vt.TokenArray(skeleton.names))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(bind))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(rest))
    jlo, jhi = skeleton.positions.min(axis=0), skeleton.positions.max(axis=0)
    skel.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, jlo)), Gf.Vec3f(*map(float, jhi))]))

    mesh = UsdGeom.Mesh.Define(stage, "/Humanoid/Body")
    pts = body.points
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(body.faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(body.faces.reshape(-1).astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr(False)
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(vertex_normals(pts, body.faces)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))])
    mesh.CreateExtentAttr(extent)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
    )
    st.Set(Vt.Vec2fArray.FromNumpy(uvs))
    st.SetIndices(Vt.IntArray.FromNumpy(uv_indices.reshape(-1).astype(np.int32)))

    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, indices.shape[1]).Set(Vt.IntArray.FromNumpy(indices.reshape(-1)))
    binding.CreateJointWeightsPrimvar(False, weights.shape[1]).Set(
        Vt.FloatArray.FromNumpy(weights.reshape(-1))
    )
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    # the SkelRoot's extent as UsdSkel computes it: the joints padded by the skinned mesh's rest extent
    root.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(root, Usd.TimeCode.Default()))
    return layer


def split_layer(layer, crate_name=TEMPLATE_DATA_NAME, limit=CRATE_ARRAY_LIMIT):
    """Split a layer into a small text layer and a crate layer with its big arrays.

    Every attribute whose value is an array longer than ``limit`` moves, whole (value and metadata such
    as interpolation), into the crate layer, under ``over`` prims at the same paths; the text layer
    keeps everything else (stage metadata, prim types, API schemas, relationships, the skeleton) and
    sublayers the crate layer as ``./crate_name``.

    Returns
    -------
    text, crate : pxr.Sdf.Layer
        Anonymous layers (usda, usdc).
    """
    from pxr import Sdf

    text = Sdf.Layer.CreateAnonymous("template.usda")
    text.TransferContent(layer)
    crate = Sdf.Layer.CreateAnonymous("template.usdc")
    big = []

    def visit(path):
        if not path.IsPrimPath():
            return
        spec = text.GetPrimAtPath(path)
        for attr in spec.attributes:
            value = attr.default
            if attr.typeName.isArray and value is not None and len(value) > limit:
                big.append(attr.path)

    text.Traverse(Sdf.Path.absoluteRootPath, visit)
    for path in sorted(big):
        # Not Sdf.CopySpec: it sets the fields in an order that depends on token addresses (it
        # differs between Python environments), and the crate writer keeps the order fields were
        # set in. Set them by hand, sorted by name, so the crate bytes are the same everywhere.
        src = text.GetAttributeAtPath(path)
        dst = Sdf.AttributeSpec(
            Sdf.CreatePrimInLayer(crate, path.GetPrimPath()),
            path.name,
            src.typeName,
            src.variability,
            src.custom,
        )
        if not dst:
            raise RuntimeError(f"could not move {path} into the crate layer")
        for key in sorted(str(k) for k in src.ListInfoKeys()):
            dst.SetInfo(key, src.GetInfo(key))
        prim = text.GetPrimAtPath(path.GetPrimPath())
        prim.RemoveProperty(prim.properties[path.name])
    text.subLayerPaths.append(f"./{crate_name}")
    return text, crate


def layer_bytes(layer, suffix):
    """The bytes of a layer as a ``suffix`` (``.usda`` / ``.usdc``) file."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"layer{suffix}"
        if not layer.Export(str(path)):
            raise RuntimeError(f"USD could not export a {suffix} layer")
        return path.read_bytes()


def template_files(skeleton, body, indices, weights, uvs, uv_indices):
    """The template's two files: {TEMPLATE_NAME: usda bytes, TEMPLATE_DATA_NAME: usdc bytes}."""
    text, crate = split_layer(template_layer(skeleton, body, indices, weights, uvs, uv_indices))
    return {
        TEMPLATE_NAME: text.ExportToString().encode("utf-8"),
        TEMPLATE_DATA_NAME: layer_bytes(crate, ".usdc"),
    }


# ---------------------------------------------------------------------------------------------------
# character.png
# ---------------------------------------------------------------------------------------------------

IMAGE_W, IMAGE_H = 768, 1024


def _seg_sdf(px, py, a, b, ra, rb):
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    return np.hypot(px - ax - t * dx, py - ay - t * dy) - (ra + (rb - ra) * t)


def _ellipse_sdf(px, py, c, r):
    qx, qy = (px - c[0]) / r[0], (py - c[1]) / r[1]
    k0 = np.hypot(qx, qy)
    k1 = np.hypot(qx / r[0], qy / r[1])
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def _box_sdf(px, py, c, half, radius):
    qx = np.abs(px - c[0]) - (half[0] - radius)
    qy = np.abs(py - c[1]) - (half[1] - radius)
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0) - radius


def _coverage(d):
    """Anti-aliased coverage of a signed distance in pixels (1-pixel ramp)."""
    return np.clip(0.5 - d, 0.0, 1.0)


def draw_character(width=IMAGE_W, height=IMAGE_H):
    """Draw the sample character: big head, wide body, short legs, arms out, patterned clothes.

    Shapes are signed-distance functions in pixels, composited front to back with "over"; colours
    are straight (unassociated) alpha.

    Returns
    -------
    numpy.ndarray
        (height, width, 4) uint8 RGBA; alpha is the silhouette (0 outside, 255 inside).
    """
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    cx = width / 2.0
    premul = np.zeros((height, width, 3))
    alpha = np.zeros((height, width))

    def paint(d, rgb):
        nonlocal premul, alpha
        c = _coverage(d)
        rgb = np.broadcast_to(np.asarray(rgb, dtype=np.float64), premul.shape)
        premul = rgb * c[..., None] + premul * (1.0 - c[..., None])
        alpha = c + alpha * (1.0 - c)

    skin = (0.98, 0.80, 0.64)
    # Legs: blue trousers with white dots.
    legs = np.minimum(
        _seg_sdf(xs, ys, (cx - 78, 690), (cx - 92, 915), 52, 46),
        _seg_sdf(xs, ys, (cx + 78, 690), (cx + 92, 915), 52, 46),
    )
    dots = np.hypot((xs % 40) - 20, (ys % 40) - 20) - 7.0
    trousers = np.where(dots < 0, 1.0, 0.0)[..., None] * np.array([1.0, 1.0, 1.0]) + np.where(
        dots < 0, 0.0, 1.0
    )[..., None] * np.array([0.15, 0.30, 0.80])
    paint(legs, trousers)
    # Shoes: red, pointing outward.
    shoes = np.minimum(
        _ellipse_sdf(xs, ys, (cx - 110, 948), (80, 40)), _ellipse_sdf(xs, ys, (cx + 110, 948), (80, 40))
    )
    paint(shoes, (0.85, 0.10, 0.12))
    paint(np.maximum(shoes, np.abs(ys - 976.0) - 5.0), (0.95, 0.95, 0.95))  # white soles
    # Arms: sleeves (striped like the shirt) to the elbow, then skin; hands are mittens with a thumb up.
    for s in (-1.0, 1.0):
        upper = _seg_sdf(xs, ys, (cx + s * 130, 440), (cx + s * 230, 455), 46, 38)
        fore = _seg_sdf(xs, ys, (cx + s * 230, 455), (cx + s * 310, 468), 34, 28)
        hand = _ellipse_sdf(xs, ys, (cx + s * 330, 470), (38, 44))
        thumb = _seg_sdf(xs, ys, (cx + s * 318, 440), (cx + s * 312, 405), 13, 11)
        paint(np.minimum(np.minimum(fore, hand), thumb), skin)
        paint(upper, _stripes(ys))
    # Body: wide rounded shirt with horizontal stripes, a belt with a buckle.
    body = _box_sdf(xs, ys, (cx, 560), (185, 175), 70)
    paint(body, _stripes(ys))
    belt = np.maximum(body, np.abs(ys - 700) - 14.0)
    paint(belt, (0.35, 0.20, 0.08))
    paint(_box_sdf(xs, ys, (cx, 700), (22, 17), 4), (0.95, 0.80, 0.15))
    # Neck and head: a big round face with brown hair, eyes, cheeks, nose and a smiling mouth.
    paint(_seg_sdf(xs, ys, (cx, 360), (cx, 400), 60, 60), skin)
    head = _ellipse_sdf(xs, ys, (cx, 230), (170, 165))
    paint(head, skin)
    hair = np.maximum(head - 2.0, -(_ellipse_sdf(xs, ys, (cx, 280), (160, 150))))
    paint(np.maximum(hair, ys - 210.0), (0.40, 0.22, 0.10))
    for s in (-1.0, 1.0):
        paint(_ellipse_sdf(xs, ys, (cx + s * 62, 235), (30, 36)), (1.0, 1.0, 1.0))
        paint(np.hypot(xs - (cx + s * 58), ys - 242) - 15.0, (0.05, 0.05, 0.10))
        paint(np.hypot(xs - (cx + s * 52), ys - 236) - 4.0, (1.0, 1.0, 1.0))
        paint(np.hypot(xs - (cx + s * 105), ys - 300) - 22.0, (0.95, 0.55, 0.60))
    paint(_ellipse_sdf(xs, ys, (cx, 285), (14, 11)), (0.90, 0.55, 0.45))
    ring = np.abs(np.hypot(xs - cx, ys - 290) - 62.0) - 7.0
    paint(np.maximum(ring, 325.0 - ys), (0.75, 0.08, 0.15))

    a8 = np.round(alpha * 255.0).astype(np.uint8)
    rgb = np.where(alpha[..., None] > 0, premul / np.maximum(alpha, 1e-12)[..., None], 0.0)
    rgb8 = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
    rgb8[a8 == 0] = 0
    return np.concatenate([rgb8, a8[..., None]], axis=-1)


def _stripes(ys):
    """Shirt colours: yellow and green horizontal stripes 36 px wide, (h, w, 3)."""
    band = (np.floor(ys / 36.0) % 2)[..., None]
    return band * np.array([0.98, 0.82, 0.10]) + (1.0 - band) * np.array([0.10, 0.62, 0.30])


def png_bytes(rgba):
    """Encode (h, w, 4) uint8 as PNG with straight alpha and compression level 6 (deterministic)."""
    import OpenImageIO as oiio

    h, w, _ = rgba.shape
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "image.png")
        spec = oiio.ImageSpec(w, h, 4, oiio.UINT8)
        spec.attribute("oiio:UnassociatedAlpha", 1)
        spec.attribute("png:compressionLevel", 6)
        out = oiio.ImageOutput.create(path)
        if out is None or not out.open(path, spec):
            raise RuntimeError(f"OpenImageIO cannot write {path}: {oiio.geterror()}")
        ok = out.write_image(np.ascontiguousarray(rgba))
        out.close()
        if not ok:
            raise RuntimeError(f"OpenImageIO failed writing {path}: {oiio.geterror()}")
        return Path(path).read_bytes()


# ---------------------------------------------------------------------------------------------------
# walk.bvh
# ---------------------------------------------------------------------------------------------------

WALK_FPS = 30
WALK_CYCLE_FRAMES = 36
WALK_CYCLES = 2


def _rot(axis, degrees):
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(axis, degrees, degrees=True)


def walk_rotations(skeleton, frames=WALK_CYCLE_FRAMES * WALK_CYCLES, cycle=WALK_CYCLE_FRAMES):
    """Local joint rotations of a procedural walk (T-pose rest, arms lowered to the sides).

    Returns
    -------
    list[list[scipy.spatial.transform.Rotation]]
        ``rot[f][j]``: local rotation of joint j at frame f, acting on column vectors in the parent frame.
    """
    from scipy.spatial.transform import Rotation

    ident = Rotation.identity()
    out = []
    for f in range(frames):
        phi = 2.0 * np.pi * f / cycle
        rots = [ident] * len(skeleton.names)

        def setr(name, r, rots=rots):
            rots[skeleton.index(name)] = r

        setr("Hips", _rot("y", 5.0 * np.sin(phi)) * _rot("z", 2.0 * np.cos(phi)))
        setr("Spine", _rot("y", -3.0 * np.sin(phi)))
        setr("Spine1", _rot("y", -3.0 * np.sin(phi)) * _rot("x", 3.0))
        setr("Neck1", _rot("x", -3.0))
        for side, ph in (("Left", phi), ("Right", phi + np.pi)):
            hip = 18.0 * np.sin(ph)  # > 0: thigh forward
            knee = 5.0 + 50.0 * max(0.0, np.cos(ph + 0.2)) ** 3  # flexes in the swing
            ankle = 6.0 * max(0.0, -np.sin(ph + 0.3)) ** 4 - 6.0 * max(0.0, np.cos(ph - 0.5)) ** 2
            setr(side + "UpLeg", _rot("x", -hip))
            setr(side + "Leg", _rot("x", knee))
            setr(side + "Foot", _rot("x", ankle))
            # Arms: lowered 72 degrees from the T-pose, swinging opposite to the leg of the same side.
            sgn = 1.0 if side == "Left" else -1.0
            swing = -18.0 * np.sin(ph)  # > 0: hand forward
            setr(side + "Arm", _rot("x", -swing) * _rot("z", -sgn * 72.0))
            setr(side + "ForeArm", _rot("y", -sgn * (15.0 + 10.0 * max(0.0, swing / 18.0))))
        out.append(rots)
    return out


def _forward_kinematics(skeleton, rots, root_pos):
    """World positions (J, 3) and rotations of one frame (BVH: world = parent_R @ (R_local, offset))."""
    n = len(skeleton.names)
    pos = np.zeros((n, 3))
    world = [None] * n
    for j in range(n):
        p = skeleton.parents[j]
        if p < 0:
            world[j] = rots[j]
            pos[j] = root_pos
        else:
            offset = skeleton.positions[j] - skeleton.positions[p]
            world[j] = world[p] * rots[j]
            pos[j] = pos[p] + world[p].apply(offset)
    return pos, world


def walk_root_positions(skeleton, rots):
    """Root (Hips) positions so that the lowest foot point touches y = 0 and the support foot does not slide.

    Foot sole points (heel, ball, toe tip) are taken on y = 0 of the rest pose. The support foot of each
    frame is the one with the lowest sole point; the hips move forward by what that foot moved back.

    Returns
    -------
    numpy.ndarray
        (F, 3) Hips positions (cm).
    """
    sole = []
    for side in ("Left", "Right"):
        foot = skeleton.index(side + "Foot")
        toe = skeleton.index(side + "ToeBase")
        end = skeleton.end_sites[side + "ToeBase"]
        heel_local = np.array([0.0, -skeleton.positions[foot][1], -6.0])
        ball_local = np.array([0.0, -skeleton.positions[toe][1], 0.0])
        tip_local = end - skeleton.positions[toe] + np.array([0.0, -end[1], 0.0])
        sole.append([(foot, heel_local), (toe, ball_local), (toe, tip_local)])
    rest_hips = skeleton.positions[0]
    rel = []  # per frame, per foot: (3 sole points, 3)
    for r in rots:
        pos, world = _forward_kinematics(skeleton, r, rest_hips)
        rel.append([[pos[j] + world[j].apply(loc) for j, loc in foot] for foot in sole])
    rel = np.array(rel)  # (F, 2, 3, 3)
    lowest = rel[..., 1].min(axis=2)  # (F, 2)
    support = np.argmin(lowest, axis=1)
    frames = len(rots)
    root = np.tile(rest_hips, (frames, 1))
    root[:, 1] -= lowest.min(axis=1)
    z = np.zeros(frames)
    for f in range(1, frames):
        s = support[f - 1]
        z[f] = z[f - 1] - (rel[f, s, :, 2].mean() - rel[f - 1, s, :, 2].mean())
    root[:, 2] = z - 0.5 * (z.min() + z.max())
    return root


def bvh_text(skeleton, rots, root_positions, fps=WALK_FPS):
    """Write a BVH (HIERARCHY + MOTION) with %.6f values: Hips 6 channels, the others 3, all ZYX."""
    lines = ["HIERARCHY"]
    children = {
        j: [c for c in range(len(skeleton.names)) if skeleton.parents[c] == j]
        for j in range(len(skeleton.names))
    }

    def fmt(v):
        return " ".join("%.6f" % (0.0 if abs(x) < 5e-7 else x) for x in v)

    def emit(j, depth):
        ind = "\t" * depth
        p = skeleton.parents[j]
        lines.append(f"{ind}{'ROOT' if p < 0 else 'JOINT'} {skeleton.names[j]}")
        lines.append(ind + "{")
        offset = np.zeros(3) if p < 0 else skeleton.positions[j] - skeleton.positions[p]
        lines.append(f"{ind}\tOFFSET {fmt(offset)}")
        if p < 0:
            lines.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            lines.append(f"{ind}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            end = skeleton.end_sites[skeleton.names[j]] - skeleton.positions[j]
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {fmt(end)}", f"{ind}\t}}"])
        lines.append(ind + "}")

    emit(0, 0)
    order = []

    def dfs(j):
        order.append(j)
        for c in children[j]:
            dfs(c)

    dfs(0)
    lines += ["MOTION", f"Frames: {len(rots)}", "Frame Time: %.6f" % (1.0 / fps)]
    for f, r in enumerate(rots):
        values = list(root_positions[f])
        for j in order:
            values += list(r[j].as_euler("ZYX", degrees=True))  # intrinsic Z, Y, X = R_z R_y R_x
        lines.append(fmt(values))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------------------------------


def _write_atomic(path, data):
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def build_template():
    """Build everything the template needs.

    Returns
    -------
    skeleton : Skeleton
        At its design positions (the mesh was lifted by ``-body.ground``, a few millimetres, so that
        its lowest point is on y = 0; the joints keep their round-number positions).
    body : Body
    indices, weights : numpy.ndarray
        (n, 4) int32 and float32.
    uvs, uv_indices : numpy.ndarray
        (u, 2) float32 and (m, 3) int32.
    """
    skeleton = build_skeleton()
    body = build_body(skeleton)
    indices, weights = skin_weights(body.points, body.faces, body.labels, len(skeleton.names))
    uvs, uv_indices = uv_atlas(body.points, body.faces)
    return skeleton, body, indices, weights, uvs, uv_indices


def generate(out_dir=SAMPLES, verbose=False):
    """Write the sample files into ``out_dir``; return {file name: seconds spent} (the template's two
    files under TEMPLATE_NAME)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    timings = {}

    t = time.perf_counter()
    skeleton, body, indices, weights, uvs, uv_indices = build_template()
    files = template_files(skeleton, body, indices, weights, uvs, uv_indices)
    # the data first: the text layer that sublayers it appears last
    _write_atomic(out_dir / TEMPLATE_DATA_NAME, files[TEMPLATE_DATA_NAME])
    _write_atomic(out_dir / TEMPLATE_NAME, files[TEMPLATE_NAME])
    timings[TEMPLATE_NAME] = time.perf_counter() - t

    t = time.perf_counter()
    _write_atomic(out_dir / IMAGE_NAME, png_bytes(draw_character()))
    timings[IMAGE_NAME] = time.perf_counter() - t

    t = time.perf_counter()
    _write_atomic(out_dir / BVH_NAME, walk_bvh_text(skeleton).encode("utf-8"))
    timings[BVH_NAME] = time.perf_counter() - t
    if verbose:
        print(f"{len(body.points)} points, {len(body.faces)} faces, topology {body.topology}")
        for name, sec in timings.items():
            print(f"{name}: {sec:.2f} s, {(out_dir / name).stat().st_size} bytes")
    return timings


def walk_bvh_text(skeleton):
    """The whole walk.bvh text for ``skeleton`` (2 cycles of 36 frames at 30 fps)."""
    rots = walk_rotations(skeleton)
    return bvh_text(skeleton, rots, walk_root_positions(skeleton, rots))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", default=str(SAMPLES), help="output folder (default: the repository's sample_stages/)"
    )
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args(argv)
    generate(args.out, verbose=not args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
