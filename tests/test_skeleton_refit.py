"""Skeleton refit (charanim_usd.fit.skeleton): barycentric joints, consistent bind/rest transforms."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.core.geometry import transform_points
from charanim_usd.errors import FitError
from charanim_usd.fit.skeleton import SkeletonRefit, joint_positions, rebuild_transforms


def slab(nx=9, ny=13, depth=0.5):
    """Two grid layers (front z=+depth, back z=-depth) overlapping in the projection."""
    xs, ys = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(0, 3, ny))
    P = np.c_[xs.ravel(), ys.ravel()]
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    nv = len(P)
    V = np.r_[np.c_[P, np.full(nv, depth)], np.c_[P, np.full(nv, -depth)]]
    F = np.r_[F, F[:, ::-1] + nv]
    return V, F


def chain():
    """Three joints up the middle plus one outside the mesh; weights by height."""
    joints = np.array([[0.0, 0.2, 0.0], [0.05, 1.5, 0.1], [0.0, 2.8, 0.0], [1.6, 1.0, 0.0]])
    parents = np.array([-1, 0, 1, 1])
    return joints, parents


def skin(V):
    y = V[:, 1]
    ji = np.c_[np.where(y < 1.5, 0, 1), np.where(y < 1.5, 1, 2)]
    w0 = np.clip((1.5 - y) / 1.5, 0, 1)
    jw = np.c_[w0, 1 - w0]
    jw[y >= 1.5] = np.c_[np.clip((3 - y[y >= 1.5]) / 1.5, 0, 1), 1 - np.clip((3 - y[y >= 1.5]) / 1.5, 0, 1)]
    return ji, jw


def random_rotations(J, rng):
    q = rng.normal(size=(J, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)
    return R


def test_identity_deformation_keeps_joints():
    V, F = slab()
    joints, parents = chain()
    ji, jw = skin(V)
    refit = SkeletonRefit(joints, V, F, ji, jw, parents)
    np.testing.assert_allclose(refit.solve(V[:, :2]), joints, atol=1e-12)
    np.testing.assert_allclose(refit.barycentric.sum(1), 1.0, atol=1e-12)
    assert refit.inside.tolist() == [True, True, True, False]


def test_affine_deformation_moves_joints_by_the_same_map():
    V, F = slab()
    joints, parents = chain()
    ji, jw = skin(V)
    refit = SkeletonRefit(joints, V, F, ji, jw, parents)
    A = np.array([[1.3, 0.4], [-0.2, 0.7]])
    t = np.array([0.5, -2.0])
    moved = refit.solve(V[:, :2] @ A + t)
    np.testing.assert_allclose(moved[:, :2], joints[:, :2] @ A + t, atol=1e-12)
    np.testing.assert_array_equal(moved[:, 2], joints[:, 2])  # depth kept


def test_nearest_in_depth_among_bound_triangles():
    V, F = slab(depth=0.5)
    joints, parents = chain()
    ji, jw = skin(V)
    # joint 1 is nearer the front layer (z = 0.1 vs +0.5 / -0.5): 0.4 against 0.6
    joints[1, 2] = 0.1
    refit = SkeletonRefit(joints, V, F, ji, jw, parents)
    assert np.all(V[F[refit.triangle[1]], 2] == 0.5)
    joints[1, 2] = -0.3
    refit = SkeletonRefit(joints, V, F, ji, jw, parents)
    assert np.all(V[F[refit.triangle[1]], 2] == -0.5)
    # bound triangles win over nearer unbound ones: bind the front layer to nothing relevant
    jw2 = jw.copy()
    ji2 = ji.copy()
    front = V[:, 2] > 0
    ji2[front] = 3  # the outside joint, not joint 1 nor its parent 0
    jw2[front] = [0.5, 0.5]
    joints[1, 2] = 0.4
    refit = SkeletonRefit(joints, V, F, ji2, jw2, parents)
    assert np.all(V[F[refit.triangle[1]], 2] == -0.5) and refit.bound[1] == 2


def test_bind_and_rest_consistent_and_lbs_identity():
    rng = np.random.default_rng(4)
    joints, parents = chain()
    J = len(parents)
    bind = np.tile(np.eye(4), (J, 1, 1))
    bind[:, :3, :3] = random_rotations(J, rng)
    bind[:, 3, :3] = joints
    new_joints = joints + rng.normal(scale=0.2, size=joints.shape)
    B, rest = rebuild_transforms(bind, parents, new_joints)
    np.testing.assert_array_equal(B[:, :3, :3], bind[:, :3, :3])  # rotations kept
    np.testing.assert_array_equal(joint_positions(B), new_joints)
    # forward kinematics of the rest transforms (world_child = local_child @ world_parent)
    world = np.empty_like(rest)
    for j in range(J):  # parents come first
        world[j] = rest[j] if parents[j] < 0 else rest[j] @ world[parents[j]]
    np.testing.assert_allclose(world, B, atol=1e-12)
    # linear blend skinning at that rest pose, bound with B: the identity
    pts = rng.normal(size=(50, 3))
    ji = rng.integers(0, J, size=(50, 3))
    jw = rng.random((50, 3))
    jw /= jw.sum(1, keepdims=True)
    skinmats = np.linalg.inv(B) @ world
    ph = np.c_[pts, np.ones(50)]
    out = np.einsum("nk,nkd->nd", jw, np.einsum("nd,nkde->nke", ph, skinmats[ji]))[:, :3]
    np.testing.assert_allclose(out, pts, atol=1e-12)


def test_front_transform_roundtrip():
    rng = np.random.default_rng(2)
    M = np.eye(4)
    M[:3, :3] = random_rotations(1, rng)[0]
    M[3, :3] = [1.0, 2.0, 3.0]
    p = rng.normal(size=(5, 3))
    np.testing.assert_allclose(transform_points(transform_points(p, M), np.linalg.inv(M)), p, atol=1e-12)
    np.testing.assert_allclose(transform_points(p, M), p @ M[:3, :3] + M[3, :3])


def test_bad_input_refused():
    V, F = slab()
    joints, parents = chain()
    ji, jw = skin(V)
    with pytest.raises(FitError, match="parent"):
        SkeletonRefit(joints, V, F, ji, jw, [-1, 0, 2, 1])
    with pytest.raises(FitError, match="joint indices"):
        SkeletonRefit(joints, V, F, ji + 10, jw, parents)
    with pytest.raises(FitError, match="non-degenerate"):
        SkeletonRefit(joints, V, np.array([[0, 0, 1]]), ji, jw, parents)
    refit = SkeletonRefit(joints, V, F, ji, jw, parents)
    with pytest.raises(FitError, match="fitted vertices"):
        refit.solve(V[:10, :2])


def test_aim_bones_turns_aimed_bones_with_their_child_and_keeps_the_others():
    """Hand case: joint 0 at the origin aims +Y at joint 1 (0, 2, 0); joint 1 has an identity
    rotation and its child (0, 2, 3) is not along its +Y; joint 2 is a leaf. Joint 1 moves to
    (2, 2, 0): joint 0 turns by 45 degrees about -Z (its +Y now (1, 1, 0)/sqrt 2, its +X turned
    alike, its scale of 2 kept), joint 1 and the leaf keep their rotations exactly."""
    from charanim_usd.fit.skeleton import aim_bones

    bind = np.stack([np.identity(4) for _ in range(3)])
    bind[0, :3, :3] *= 2.0  # a scaled joint: the scale goes along
    bind[1, 3, :3] = (0.0, 2.0, 0.0)
    bind[2, 3, :3] = (0.0, 2.0, 3.0)
    parents = np.array([-1, 0, 1])
    joints = np.array([[0.0, 0.0, 0.0], [2.0, 2.0, 0.0], [2.0, 2.0, 3.0]])
    upper = aim_bones(bind, parents, joints)
    s = np.sqrt(0.5)
    np.testing.assert_allclose(
        upper[0], 2.0 * np.array([[s, -s, 0.0], [s, s, 0.0], [0.0, 0.0, 1.0]]), atol=1e-12
    )
    np.testing.assert_array_equal(upper[1], bind[1, :3, :3])
    np.testing.assert_array_equal(upper[2], bind[2, :3, :3])
    # and rebuild_transforms uses it: rest is consistent, FK of rest gives bind back
    B, rest = rebuild_transforms(bind, parents, joints)
    np.testing.assert_allclose(B[0, :3, :3], upper[0], atol=1e-12)
    np.testing.assert_allclose(rest[1] @ B[0], B[1], atol=1e-12)
    np.testing.assert_allclose(rest[2] @ B[1], B[2], atol=1e-12)
