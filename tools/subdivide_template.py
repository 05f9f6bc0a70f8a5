"""Larger templates made from a smaller one: midpoint subdivision with the skin weights carried over.

Every triangle is split into four at its edge midpoints (the points stay where the coarse surface is,
so the shape, the skeleton and the silhouette do not change; a closed mesh of V points becomes one of
about 4V). A midpoint's skin influences are the mean of its edge's two ends (the union of their
joints, the ``elementSize`` largest kept, renormalized); vertex and varying primvars are averaged the
same way, face-varying ones per face corner (indexed ones keep their indexing), uniform ones repeated
for the four children. Polygons of more than three corners are fanned into triangles first.

Deterministic (same input, same levels: same output); the result is a flattened copy of the input
stage with its meshes replaced, written as usdc. Used by ``bench/bench_scale.py`` and
``tests/test_scale.py``.

Run: python tools/subdivide_template.py IN.usda OUT.usdc --levels 2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import charanim_usd  # noqa: F401  (registers the schemas before pxr's registry is built)
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

__all__ = ["subdivide_arrays", "subdivide_stage"]


def _fan(counts: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of polygon corner lists: (T, 3) corner positions into ``indices`` and the
    (T,) face each triangle came from."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face = np.repeat(np.arange(counts.size), np.maximum(counts - 2, 0))
    k = np.arange(face.size) - np.repeat(
        np.cumsum(np.maximum(counts - 2, 0)) - np.maximum(counts - 2, 0), np.maximum(counts - 2, 0)
    )
    s = starts[face]
    corners = np.stack([s, s + k + 1, s + k + 2], axis=1)
    return corners, face


def _edge_midpoints(F: np.ndarray, n: int):
    """Unique undirected edges of triangles ``F`` (m, 3): (E, 2) edge ends and the (m, 3) new index
    (n + edge number) of the midpoint of each triangle's edge k (corner k to corner k+1)."""
    a = F.ravel()
    b = np.roll(F, -1, axis=1).ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo.astype(np.int64) * (n + 1) + hi
    uniq, inv = np.unique(key, return_inverse=True)
    edges = np.stack([uniq // (n + 1), uniq % (n + 1)], axis=1)
    return edges, (n + inv).reshape(F.shape)


def _children(F: np.ndarray, mid: np.ndarray) -> np.ndarray:
    """The four triangles (4m, 3) of each triangle (a, b, c) with midpoints (ab, bc, ca)."""
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    return np.stack(
        [np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]], axis=1
    ).reshape(-1, 3)


def _mean_influences(ji: np.ndarray, jw: np.ndarray, edges: np.ndarray, n_joints: int):
    """Influences (E, k) of the edge midpoints: the mean of the two ends' weights, k largest kept."""
    k = ji.shape[1]
    dense = np.zeros((edges.shape[0], n_joints))
    rows = np.arange(edges.shape[0])[:, None]
    for end in (0, 1):
        np.add.at(dense, (np.repeat(rows, k, axis=1), ji[edges[:, end]]), 0.5 * jw[edges[:, end]])
    top = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(dense, top, axis=1)
    s = w.sum(axis=1, keepdims=True)
    w = np.where(s > 0, w / np.where(s > 0, s, 1.0), 0.0)
    return np.where(w > 0, top, 0).astype(np.int32), w.astype(np.float32)


def subdivide_arrays(points, tri_corners, vertex_data=(), corner_data=(), face_data=()):
    """One level of midpoint subdivision of a triangle mesh and its data.

    Parameters
    ----------
    points : (n, 3) array of float
    tri_corners : (m, 3) array of int
        Vertex index of each triangle corner.
    vertex_data : sequence of (n, d) arrays
        Per-vertex data averaged at the midpoints.
    corner_data : sequence of (values (c, d), indices (m, 3)) pairs
        Face-varying data: each triangle corner's value index; midpoints averaged per face edge.
    face_data : sequence of (m, ...) arrays
        Per-triangle data repeated for the four children.

    Returns
    -------
    points (n + E, 3), triangles (4m, 3), vertex data, corner data (values, indices (4m, 3)), face data,
    and the (E, 2) edges whose midpoints were added.
    """
    P = np.asarray(points, dtype=np.float64)
    F = np.asarray(tri_corners, dtype=np.int64)
    edges, mid = _edge_midpoints(F, len(P))
    P2 = np.concatenate([P, 0.5 * (P[edges[:, 0]] + P[edges[:, 1]])])
    V2 = [np.concatenate([d, (0.5 * (d[edges[:, 0]] + d[edges[:, 1]])).astype(d.dtype)]) for d in vertex_data]
    C2 = []
    for values, idx in corner_data:
        cedges, cmid = _edge_midpoints(np.asarray(idx, np.int64), len(values))
        vals = np.concatenate(
            [values, (0.5 * (values[cedges[:, 0]] + values[cedges[:, 1]])).astype(values.dtype)]
        )
        C2.append((vals, _children(np.asarray(idx, np.int64), cmid)))
    D2 = [np.repeat(np.asarray(d), 4, axis=0) for d in face_data]
    return P2, _children(F, mid), V2, C2, D2, edges


def _subdivide_mesh(mesh: UsdGeom.Mesh, levels: int) -> None:
    """Replace ``mesh``'s topology, points and primvars by their ``levels``-times subdivided versions."""
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
    corners, face_of_tri = _fan(counts, fvi)
    F = fvi[corners]
    P = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    ji_pv, jw_pv = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    k = ji_pv.GetElementSize()
    ji = np.asarray(ji_pv.Get(), dtype=np.int64).reshape(len(P), k)
    jw = np.asarray(jw_pv.Get(), dtype=np.float64).reshape(len(P), k)
    n_joints = int(ji.max(initial=0)) + 1
    skip = {ji_pv.GetName(), jw_pv.GetName()}
    vert, corner, uniform = [], [], []
    for pv in UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvars():
        if pv.GetName() in skip or not pv.HasValue():
            continue
        interp = pv.GetInterpolation()
        vals = np.asarray(pv.Get())
        if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(vals) == len(P):
            vert.append((pv, vals))
        elif interp == UsdGeom.Tokens.faceVarying:
            idx = np.asarray(pv.GetIndices(), np.int64) if pv.IsIndexed() else np.arange(len(fvi))
            corner.append((pv, vals, idx[corners]))
        elif interp == UsdGeom.Tokens.uniform:
            uniform.append((pv, vals[face_of_tri]))
    normals = mesh.GetNormalsAttr()
    nrm = np.asarray(normals.Get()) if normals.HasValue() else None
    if nrm is not None and len(nrm) != len(P):
        nrm = None
        normals.Clear()
    for _ in range(levels):
        vdata = [v for _, v in vert] + ([nrm] if nrm is not None else [])
        P, F2, vdata, cdata, udata, edges = subdivide_arrays(
            P, F, vdata, [(v, i) for _, v, i in corner], [u for _, u in uniform]
        )
        mji, mjw = _mean_influences(ji, jw, edges, n_joints)
        ji = np.concatenate([ji, mji])
        jw = np.concatenate([jw, mjw])
        if nrm is not None:
            nrm = vdata.pop()
            nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        vert = [(pv, v) for (pv, _), v in zip(vert, vdata)]
        corner = [(pv, v, i) for (pv, _, _), (v, i) in zip(corner, cdata)]
        uniform = [(pv, u) for (pv, _), u in zip(uniform, udata)]
        F = F2
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(F), 3, np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(F.ravel().astype(np.int32)))
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(P.astype(np.float32)))
    if nrm is not None:
        normals.Set(Vt.Vec3fArray.FromNumpy(nrm.astype(np.float32)))
    ji_pv.Set(Vt.IntArray.FromNumpy(ji.astype(np.int32).ravel()))
    jw_pv.Set(Vt.FloatArray.FromNumpy(jw.astype(np.float32).ravel()))
    for pv, v in vert:
        pv.Set(type(pv.Get()).FromNumpy(np.ascontiguousarray(v)))
    for pv, v, i in corner:
        pv.Set(type(pv.Get()).FromNumpy(np.ascontiguousarray(v)))
        pv.SetIndices(Vt.IntArray.FromNumpy(i.ravel().astype(np.int32)))
    for pv, u in uniform:
        pv.Set(type(pv.Get()).FromNumpy(np.ascontiguousarray(u)))


def subdivide_stage(src, dst, levels: int) -> int:
    """Write to ``dst`` (usdc) a flattened copy of the stage ``src`` with every skinned mesh subdivided
    ``levels`` times; returns the new total point count of the skinned meshes."""
    layer = Usd.Stage.Open(str(src)).Flatten()
    stage = Usd.Stage.Open(layer)
    total = 0
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or not UsdSkel.BindingAPI(prim).GetJointIndicesPrimvar().HasValue():
            continue
        mesh = UsdGeom.Mesh(prim)
        _subdivide_mesh(mesh, levels)
        total += len(mesh.GetPointsAttr().Get())
    out = Sdf.Layer.CreateNew(str(dst))
    out.TransferContent(stage.GetRootLayer())
    out.Save()
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--levels", type=int, default=1)
    args = ap.parse_args(argv)
    n = subdivide_stage(args.src, args.dst, args.levels)
    print(f"{args.dst}: {n} points")
    return 0


if __name__ == "__main__":
    sys.exit(main())
