"""charanim_usd.anim.lbs: hand-computed cases, invariants, fast == reference, and pxr cross-checks."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, UsdSkel, Vt

from charanim_usd.anim import lbs
from charanim_usd.errors import HierarchyError, SkinningError


def _rig(n=300, n_joints=7, k=3, n_frames=4, seed=1):
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)])
    quats = rng.normal(size=(n_frames + 1, n_joints, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    trans = rng.normal(size=(n_frames + 1, n_joints, 3))
    scales = rng.uniform(0.5, 1.5, size=(n_frames + 1, n_joints, 3))
    local = lbs.make_transforms(trans, quats, scales)
    bind = lbs.local_to_skel(local[0], parents)
    skel = lbs.local_to_skel(local[1:], parents)
    points = rng.normal(size=(n, 3))
    indices = rng.integers(0, n_joints, size=(n, k))
    weights = rng.random((n, k))
    weights /= weights.sum(axis=1, keepdims=True)
    geom_bind = lbs.make_transforms([0.3, -1.0, 2.0], quats[0, 0], [2.0, 2.0, 2.0])
    return points, indices, weights, geom_bind, bind, skel, parents


def test_make_transform_matches_usdskel():
    rng = np.random.default_rng(3)
    for _ in range(10):
        t = rng.normal(size=3).astype(np.float32)
        q = rng.normal(size=4).astype(np.float32)  # deliberately not unit: USD does not renormalize
        s = rng.uniform(0.2, 3.0, 3).astype(np.float16)
        ours = lbs.make_transforms(t, q, s)
        theirs = np.array(
            UsdSkel.MakeTransform(Gf.Vec3f(*t.tolist()), Gf.Quatf(*q.tolist()), Gf.Vec3h(*s.tolist()))
        )
        np.testing.assert_allclose(ours, theirs, atol=2e-6 * max(1.0, np.abs(theirs).max()))


def test_quaternion_90_degrees_about_z_maps_x_to_y():
    half = np.sqrt(0.5)
    m = lbs.make_transforms([0, 0, 0], [half, 0, 0, half])
    np.testing.assert_allclose(np.array([1.0, 0, 0, 1]) @ m, [0, 1, 0, 1], atol=1e-15)


def test_local_to_skel_matches_usdskel_and_allows_any_parent_order():
    points, indices, weights, gb, bind, skel, parents = _rig()
    rng = np.random.default_rng(0)
    local = lbs.make_transforms(rng.normal(size=(7, 3)), rng.normal(size=(7, 4)))
    topo = UsdSkel.Topology(Vt.IntArray(parents.tolist()))
    theirs = np.array(UsdSkel.ConcatJointTransforms(topo, Vt.Matrix4dArray.FromNumpy(local)))
    ours = lbs.local_to_skel(local, parents)
    for j, p in enumerate(parents):  # the definition, joint by joint
        expected = local[j] if p < 0 else local[j] @ ours[p]
        np.testing.assert_allclose(ours[j], expected, atol=1e-12)
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    # reversed joint order (children before parents) composes to the same matrices
    perm = np.arange(7)[::-1]
    inv = np.argsort(perm)
    parents_perm = np.where(parents[perm] < 0, -1, inv[np.maximum(parents[perm], 0)])
    np.testing.assert_allclose(lbs.local_to_skel(local[perm], parents_perm), ours[perm], atol=1e-12)
    with pytest.raises(HierarchyError):
        lbs.local_to_skel(local[:2], [1, 0])  # a cycle


def test_rest_pose_returns_rest_points():
    points, indices, weights, gb, bind, skel, parents = _rig()
    rest = points @ gb[:3, :3] + gb[3, :3]
    np.testing.assert_allclose(lbs.reference(points, indices, weights, gb, bind, bind), rest, atol=1e-11)
    skinner = lbs.LinearBlendSkinner(points, indices, weights, gb, bind)
    np.testing.assert_allclose(skinner.solve(bind), rest, atol=1e-11)
    np.testing.assert_allclose(skinner.solve(np.stack([bind, bind]))[1], rest, atol=1e-11)


def test_two_joints_half_half_hand_computed():
    # joint 0 fixed at the origin; joint 1 at (1, 0, 0) rotated 90 degrees about z.
    half = np.sqrt(0.5)
    bind = lbs.make_transforms([[0, 0, 0], [1, 0, 0]], [[1, 0, 0, 0], [1, 0, 0, 0]])
    posed = lbs.make_transforms([[0, 0, 0], [1, 0, 0]], [[1, 0, 0, 0], [half, 0, 0, half]])
    point = np.array([[2.0, 0.0, 0.0]])
    # joint 0 leaves it at (2, 0, 0); joint 1 rotates its offset (1, 0, 0) to (0, 1, 0): (1, 1, 0)
    expected = np.array([[1.5, 0.5, 0.0]])
    args = (point, [[0, 1]], [[0.5, 0.5]], np.eye(4), bind)
    np.testing.assert_allclose(lbs.reference(*args, posed), expected, atol=1e-15)
    np.testing.assert_allclose(lbs.LinearBlendSkinner(*args).solve(posed), expected, atol=1e-15)


def test_fast_path_equals_reference_and_usdskel():
    points, indices, weights, gb, bind, skel, parents = _rig(n=500, k=4, n_frames=5)
    indices[::7, 1] = indices[::7, 0]  # a joint listed twice for one point: weights add up
    weights[::5, 2] = 0.0  # zero weights are skipped
    fast = lbs.LinearBlendSkinner(points, indices, weights, gb, bind).solve(skel)
    assert fast.shape == (5, 500, 3)
    ref = np.stack([lbs.reference(points, indices, weights, gb, bind, s) for s in skel])
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    # UsdSkel itself on the same inputs (float32 points: compare to float precision)
    for f in range(len(skel)):
        xf = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(lbs.skinning_transforms(skel[f], bind)))
        pts = Vt.Vec3fArray.FromNumpy(points.astype(np.float32))
        assert UsdSkel.SkinPointsLBS(
            Gf.Matrix4d(gb.tolist()),
            xf,
            Vt.IntArray(indices.ravel().tolist()),
            Vt.FloatArray(weights.ravel().tolist()),
            4,
            pts,
        )
        np.testing.assert_allclose(np.asarray(pts), ref[f], atol=1e-5 * np.abs(ref[f]).max())


def test_weights_are_not_renormalized():
    bind = np.eye(4)[None]
    skel = lbs.make_transforms([[1.0, 2.0, 3.0]], [[1, 0, 0, 0]])
    out = lbs.LinearBlendSkinner([[1.0, 1.0, 1.0]], [[0]], [[0.5]], np.eye(4), bind).solve(skel)
    np.testing.assert_allclose(out, [[1.0, 1.5, 2.0]], atol=1e-15)


def test_bad_influences_raise():
    bind = np.tile(np.eye(4), (2, 1, 1))
    with pytest.raises(SkinningError, match="out of range"):
        lbs.LinearBlendSkinner([[0, 0, 0]], [[2]], [[1.0]], np.eye(4), bind)
    with pytest.raises(SkinningError, match="must both be"):
        lbs.LinearBlendSkinner([[0, 0, 0]], [[0, 1]], [[1.0]], np.eye(4), bind)
    skinner = lbs.LinearBlendSkinner([[0, 0, 0]], [[1]], [[1.0]], np.eye(4), bind)
    with pytest.raises(SkinningError, match="skeleton-space transforms"):
        skinner.solve(np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(SkinningError, match="singular"):
        lbs.LinearBlendSkinner([[0, 0, 0]], [[0]], [[1.0]], np.eye(4), np.zeros((1, 4, 4)))
