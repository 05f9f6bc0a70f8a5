"""Fold-over repair (charanim_usd.fit.foldover and fit.barrier): built folds are lifted, pinned vertices never move."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.core.geometry import triangle_signed_areas as signed_areas
from charanim_usd.fit.barrier import _THETA, _Barrier, _chi, _eigensystem, _fatten, barrier_untangle
from charanim_usd.fit.foldover import _nearest_in_kernel, ear_targets, folded, pull_towards, reembed, untangle


def grid(nx=8, ny=7):
    xs, ys = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    P = np.c_[xs.ravel(), ys.ravel()]
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    boundary = np.unique(np.r_[idx[0], idx[-1], idx[:, 0], idx[:, -1]])
    return P, F, idx, boundary


def test_single_vertex_fold_is_lifted_and_pins_stay():
    P, F, idx, boundary = grid()
    X = P.copy()
    v = idx[3, 3]
    X[v] += [2.3, 0.4]  # across its right neighbours: its left triangles turn over
    before = folded(P, X, F)
    assert before.sum() >= 2
    Y, remaining, moved = untangle(P, X, F, boundary)
    assert remaining == 0 and folded(P, Y, F).sum() == 0
    np.testing.assert_array_equal(Y[boundary], X[boundary])
    # only what had to move moved: the other interior vertices are where they were
    assert 1 <= moved <= 8
    untouched = np.setdiff1d(np.arange(len(P)), np.r_[v, F[before].ravel()])
    changed = np.flatnonzero(np.any(Y != X, axis=1))
    assert len(np.intersect1d(changed, untouched)) <= moved
    # the repaired triangles have at least the margin (2% of their rest area, scale about 1)
    s = signed_areas(Y, F)
    assert s.min() > 0.0


def test_two_layer_fold_with_pinned_rim():
    """A strip folded onto itself by pinned rim vertices (a projected rim sliver): repaired."""
    P, F, idx, boundary = grid(10, 4)
    X = P.copy()
    row = idx[1, 2:8]
    X[row, 1] = -0.6  # a row of free vertices pulled below the pinned bottom edge
    assert folded(P, X, F).sum() >= 6
    Y, remaining, _ = untangle(P, X, F, boundary)
    assert remaining == 0
    np.testing.assert_array_equal(Y[boundary], P[boundary])
    assert np.all(np.isfinite(Y))


def test_nothing_changes_without_a_fold():
    P, F, _, boundary = grid()
    rng = np.random.default_rng(3)
    X = P + rng.normal(scale=0.05, size=P.shape)
    assert folded(P, X, F).sum() == 0
    Y, remaining, moved = untangle(P, X, F, boundary)
    assert remaining == 0 and moved == 0
    np.testing.assert_array_equal(Y, X)


@pytest.mark.parametrize("seed", range(6))
def test_never_more_folds_and_pins_fixed(seed):
    P, F, _, boundary = grid(12, 10)
    rng = np.random.default_rng(seed)
    X = P + rng.normal(scale=0.45, size=P.shape)
    n0 = folded(P, X, F).sum()
    Y, remaining, _ = untangle(P, X, F, boundary)
    assert remaining == folded(P, Y, F).sum() <= n0
    np.testing.assert_array_equal(Y[boundary], X[boundary])


def test_back_facing_triangles_are_not_repaired():
    P, F, _, boundary = grid()
    Fb = F[:, ::-1]  # every triangle clockwise at rest: none is front-facing
    X = P.copy()
    X[10] += [3.0, 0.0]
    Y, remaining, moved = untangle(P, X, Fb, boundary)
    assert remaining == 0 and moved == 0
    np.testing.assert_array_equal(Y, X)


def test_nearest_in_kernel_hand_case():
    # kernel = unit square [0,1]^2: x >= 0, -x >= -1, y >= 0, -y >= -1
    N = np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]] * 3)
    c = np.array([[0.0, -1.0, 0.0, -1.0]] * 3)
    P = np.array([[0.5, 0.5], [2.0, 0.3], [-1.0, 3.0]])
    X, ok = _nearest_in_kernel(P, N, c, np.ones((3, 4), bool))
    assert ok.all()
    np.testing.assert_allclose(X, [[0.5, 0.5], [1.0, 0.3], [0.0, 1.0]], atol=1e-12)
    # x >= 1 and x <= 0: empty
    X, ok = _nearest_in_kernel(P[:1], N[:1, :2], np.array([[1.0, 0.0]]), np.ones((1, 2), bool))
    assert not ok[0]


def test_ear_target_is_nudged_inwards():
    # a ring of 4 loop vertices around one interior vertex; triangle (0, 1, 2) is an ear of the loop
    rest = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.2]])
    faces = np.array([[0, 1, 2], [0, 2, 4], [2, 3, 4], [3, 0, 4]])
    loop = np.array([0, 1, 2, 3])
    targets = rest[loop].copy()
    targets[1] = [0.9, 1.1]  # the drawing turns the other way at vertex 1: the ear is clockwise
    assert signed_areas(np.r_[targets, rest[4:]], faces[:1])[0] < 0
    moved_targets, moved = ear_targets(rest, targets, faces, loop, keep=[0, 2])
    np.testing.assert_array_equal(moved, [1])
    np.testing.assert_array_equal(moved_targets[[0, 2, 3]], targets[[0, 2, 3]])
    area = signed_areas(np.r_[moved_targets, rest[4:]], faces[:1])[0]
    assert area > 0
    # exactly the margin: 2% of the ear's rest area (2.0), scaled by the loops' area ratio
    assert area == pytest.approx(0.02 * 2.0 * _loop_ratio(rest[loop], targets), rel=1e-9)
    # nothing to do when no ear is turned over
    same, none = ear_targets(rest, rest[loop], faces, loop)
    np.testing.assert_array_equal(same, rest[loop])
    assert len(none) == 0


def _loop_ratio(a, b):
    def shoelace(p):
        return 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])

    return abs(shoelace(b)) / abs(shoelace(a))


def test_reembed_unmirrors_a_patch_that_untangle_cannot():
    """The interior of a 10 x 10 grid mirrored left-right inside its pinned border: a local minimum of
    the monotone untangler; the Tutte re-embedding lifts every fold."""
    P, F, _, boundary = grid(10, 10)
    X = P.copy()
    inner = np.setdiff1d(np.arange(len(P)), boundary)
    X[inner, 0] = 9.0 - X[inner, 0]
    assert folded(P, X, F).sum() >= 100
    _, stuck, _ = untangle(P, X, F, boundary)
    assert stuck > 0
    Y, regions = reembed(P, X, F, boundary)
    assert regions == 1
    assert folded(P, Y, F).sum() == 0
    np.testing.assert_array_equal(Y[boundary], X[boundary])
    # uniform barycentric weights on this grid (six neighbours, the two diagonal ones opposite): every
    # interior vertex at the mean of its neighbours is exactly the unmirrored grid
    np.testing.assert_allclose(Y, P, atol=1e-9)


def test_reembed_keeps_what_it_cannot_improve_and_leaves_the_rest():
    P, F, idx, boundary = grid()
    X = P.copy()
    Y, regions = reembed(P, X, F, boundary)  # no fold: nothing to do
    assert regions == 0
    np.testing.assert_array_equal(Y, X)
    # a fold next to the pinned border, far from a vertex two cells away that must not move
    X[idx[1, 1]] = [-0.5, -0.5]
    n0 = folded(P, X, F).sum()
    Y, regions = reembed(P, X, F, boundary, rings=1)
    assert folded(P, Y, F).sum() <= n0
    far = idx[5, 6]
    np.testing.assert_array_equal(Y[far], X[far])
    np.testing.assert_array_equal(Y[boundary], X[boundary])
    # back-facing triangles (all clockwise at rest) are never front-facing: nothing to repair
    Yb, rb = reembed(P, X, F[:, ::-1], boundary)
    assert rb == 0
    np.testing.assert_array_equal(Yb, X)


def horseshoe():
    """A 14 x 14 grid whose pinned border is a horseshoe (the top edge pushed 9 cells down between two
    prongs) and whose interior is still the square: the local steps cannot lift all of its folds."""
    P, F, idx, boundary = grid(14, 14)
    X = P.copy()
    top = boundary[P[boundary, 1] == 13]
    X[top, 1] = 13 - 9.0 * np.exp(-(((P[top, 0] - 6.5) / 2.5) ** 2))
    return P, F, boundary, X


def test_barrier_lifts_the_folds_the_local_steps_leave():
    P, F, boundary, X = horseshoe()
    Z, _ = reembed(P, X, F, boundary)
    W, stuck, _ = untangle(P, Z, F, boundary)
    assert stuck > 0  # the local steps alone leave folds here
    Y, remaining, moved = barrier_untangle(P, W, F, boundary, max_move=1.0)
    assert remaining == 0 and folded(P, Y, F).sum() == 0
    assert moved > 0
    np.testing.assert_array_equal(Y[boundary], W[boundary])
    assert np.all(np.isfinite(Y))
    # every triangle keeps a margin that survives rounding to float32 (as the stage stores points)
    assert signed_areas(Y.astype(np.float32).astype(np.float64), F).min() > 0.0


def test_barrier_changes_nothing_without_a_fold_and_keeps_far_vertices():
    P, F, idx, boundary = grid()
    rng = np.random.default_rng(4)
    X = P + rng.normal(scale=0.05, size=P.shape)
    Y, remaining, moved = barrier_untangle(P, X, F, boundary)
    assert remaining == 0 and moved == 0
    np.testing.assert_array_equal(Y, X)
    # one folded vertex: only its region (rings around the fold) may move
    P, F, idx, boundary = grid(16, 16)
    X = P.copy()
    X[idx[3, 3]] += [2.3, 0.4]
    Y, remaining, _ = barrier_untangle(P, X, F, boundary, rings=(2,), max_move=1.0)
    assert remaining == 0
    far = idx[10:, 10:].ravel()
    np.testing.assert_array_equal(Y[far], X[far])
    # the fix moves that vertex 2.3 cells back, 15 % of the grid's height: over max_move, it is refused
    n0 = folded(P, X, F).sum()
    Y, remaining, moved = barrier_untangle(P, X, F, boundary, rings=(2,), max_move=0.1)
    assert remaining == n0 and moved == 0
    np.testing.assert_array_equal(Y, X)


def test_barrier_energy_derivatives_match_finite_differences():
    """The gradient and the Hessian (before its projection on the PSD cone) of the untangling energy."""
    P, F, idx, boundary = grid(5, 5)
    rng = np.random.default_rng(5)
    X = P + rng.normal(scale=0.15, size=P.shape)
    free = np.setdiff1d(np.arange(len(P)), boundary)
    T = F[np.any(np.isin(F, free), axis=1)]
    bar = _Barrier(_fatten(P[T], 0.05), X, T, free, np.zeros(len(T), dtype=np.int64))
    x = X[free].ravel()
    eps = np.full(len(T), 0.3)
    _, g, H = bar.energy(x, eps, 1, derivatives=True)
    h = 1e-6
    fd = np.array(
        [
            (bar.energy(x + h * e, eps, 1)[0] - bar.energy(x - h * e, eps, 1)[0]) / (2 * h)
            for e in np.eye(len(x))
        ]
    )
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(g).max())
    _, _, H = bar.energy(x, eps, 1, derivatives=True, project=False)
    fdH = np.array(
        [
            (bar.energy(x + h * e, eps, 1, True)[1] - bar.energy(x - h * e, eps, 1, True)[1]) / (2 * h)
            for e in np.eye(len(x))
        ]
    )
    np.testing.assert_allclose(H.toarray(), fdH, rtol=1e-4, atol=1e-5 * np.abs(fdH).max())
    # the projected Hessian is positive semi-definite (Newton steps go downhill)
    _, _, Hp = bar.energy(x, eps, 1, derivatives=True)
    assert np.linalg.eigvalsh(Hp.toarray()).min() > -1e-9 * np.abs(fdH).max()
    # the upper triangle the factorization is given, from the pattern: numpy's triu of the matrix
    np.testing.assert_array_equal(bar.upper(Hp).toarray(), np.triu(Hp.toarray()))
    act = np.flatnonzero(np.arange(len(x)) % 3 != 1)  # some dofs' rows and columns
    for _ in range(2):  # the kept pattern, then reused
        np.testing.assert_array_equal(bar.upper(Hp, act).toarray(), np.triu(Hp.toarray()[np.ix_(act, act)]))


def test_fatten_lifts_only_slivers_and_keeps_orientation():
    tri = np.array(
        [
            [[0.0, 0.0], [10.0, 0.0], [5.0, 0.01]],  # a sliver: area 0.05, 0.05 L^2 = 5
            [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
        ]
    )  # fine as it is
    out = _fatten(tri, 0.05)
    np.testing.assert_array_equal(out[1], tri[1])
    area = 0.5 * (
        (out[0, 1, 0] - out[0, 0, 0]) * (out[0, 2, 1] - out[0, 0, 1])
        - (out[0, 2, 0] - out[0, 0, 0]) * (out[0, 1, 1] - out[0, 0, 1])
    )
    assert area == pytest.approx(0.05 * 100.0)
    assert out[0, 2, 0] == pytest.approx(5.0)  # lifted straight off the long edge


def test_closed_form_eigensystem_is_the_energy_hessian():
    """The analytic eigensystem (signed SVD frame) rebuilds the finite-difference Hessian of the
    per-triangle energy f(J), inverted and upright J alike, with orthonormal eigenvectors."""
    rng = np.random.default_rng(6)
    h = 1e-5
    for _ in range(20):
        j0, eps = rng.normal(size=4), float(rng.uniform(0.05, 1.0))

        def f(j, eps=eps):
            d = j[0] * j[3] - j[1] * j[2]
            return ((1 - _THETA) * j @ j + _THETA * (d * d + 1)) / _chi(np.array(d), eps)

        fd = np.array(
            [
                [
                    (
                        f(j0 + h * a + h * b)
                        - f(j0 + h * a - h * b)
                        - f(j0 - h * a + h * b)
                        + f(j0 - h * a - h * b)
                    )
                    / (4 * h * h)
                    for b in np.eye(4)
                ]
                for a in np.eye(4)
            ]
        )
        d = j0[0] * j0[3] - j0[1] * j0[2]
        s = np.sqrt(eps * eps + d * d)
        c = _chi(np.array([d]), eps)
        a = np.array([(1 - _THETA) * j0 @ j0 + _THETA * (d * d + 1)])
        V, lam = _eigensystem(j0[None], np.array([d]), a, c, c / s, np.array([0.5 * eps * eps / s**3]))
        np.testing.assert_allclose(V[0].T @ V[0], np.eye(4), atol=1e-12)
        np.testing.assert_allclose((V[0] * lam[0]) @ V[0].T, fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


def test_local_solvers_grouped_by_star_size_equal_the_padded_batch():
    """The nearest kernel point and the max-min move are the same whether a batch of stars of mixed
    sizes is padded to its largest star or cut per group (foldover._by_width)."""
    from charanim_usd.fit.foldover import _GROUP_ROWS, _by_width, _max_min

    rng = np.random.default_rng(3)
    m, k = 3 * _GROUP_ROWS, 10
    sizes = rng.choice([4, 5, 6, 7, 8, 10], size=m)
    valid = np.arange(k)[None, :] < sizes[:, None]
    ang = rng.uniform(0, 2 * np.pi, size=(m, k))
    N = np.stack([np.cos(ang), np.sin(ang)], axis=-1) * rng.uniform(0.5, 2.0, size=(m, k, 1))
    P = rng.normal(size=(m, 2))
    c = np.einsum("mkd,md->mk", N, P) + rng.normal(scale=0.5, size=(m, k))  # some violated
    X0, f0 = _nearest_in_kernel(P, N, c, valid)
    X1, f1 = _by_width(_nearest_in_kernel, P, N, c, valid)
    np.testing.assert_array_equal(f0, f1)
    np.testing.assert_allclose(X1[f0], X0[f0], atol=1e-12)
    soft = valid & (np.einsum("mkd,md->mk", N, P) < c)
    radius = np.full(m, 1.0)
    V0 = _max_min(P, N, c, valid, soft, radius)
    V1 = _by_width(_max_min, P, N, c, valid, soft, radius)
    # the same optimum value (ties between equally good vertices may be broken differently)
    nrm = np.linalg.norm(N, axis=2)

    def worst(V):
        d = (np.einsum("mkd,md->mk", N, V) - c) / nrm
        return np.where(soft, d, np.inf).min(axis=1)

    np.testing.assert_allclose(worst(V1), worst(V0), atol=1e-9)
    assert len(np.unique(np.minimum(sizes, 9))) > 2  # the batch really had several groups


def test_max_min_enumerates_only_triples_with_a_soft_constraint():
    """The max-min move enumerates the triples whose first member is one of the row's soft
    constraints; against every triple (written here), the same optimum on rows whose start point
    keeps every hard half-plane, as the untangler's are."""
    import itertools

    from charanim_usd.fit.foldover import _max_min

    rng = np.random.default_rng(11)
    m, k = 200, 7
    P = rng.normal(size=(m, 2))
    N = rng.normal(size=(m, k, 2))
    valid = rng.random((m, k)) < 0.9
    soft = valid & (rng.random((m, k)) < 0.3)
    dot = np.einsum("mkd,md->mk", N, P)
    gap = np.abs(rng.normal(size=(m, k)))
    c = np.where(soft, dot + gap, dot - gap)  # soft lines violated at P, hard ones kept
    radius = np.full(m, 0.7)
    V = _max_min(P, N, c, valid, soft, radius)
    nrm = np.linalg.norm(N, axis=2)

    def value(v, i):
        d = (N[i] @ v - c[i]) / nrm[i]
        hard = valid[i] & ~soft[i]
        if np.any(d[hard] < -1e-9) or np.any(np.abs(v - P[i]) > radius[i] + 1e-9):
            return -np.inf
        return np.min(np.where(soft[i], d, np.inf)) if soft[i].any() else np.inf

    for i in range(m):
        if not soft[i].any():
            np.testing.assert_array_equal(V[i], P[i])
            continue
        rows = [np.r_[N[i, j] / nrm[i, j], -1.0 if soft[i, j] else 0.0] for j in range(k) if valid[i, j]]
        rhs = [c[i, j] / nrm[i, j] for j in range(k) if valid[i, j]]
        for e in np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]]):  # |v - P|_inf <= radius
            rows.append(np.r_[e, 0.0])
            rhs.append(e @ P[i] - radius[i])
        best = value(P[i], i)
        for a, b, d in itertools.combinations(range(len(rows)), 3):
            A = np.array([rows[a], rows[b], rows[d]])
            if abs(np.linalg.det(A)) > 1e-12:
                x = np.linalg.solve(A, [rhs[a], rhs[b], rhs[d]])
                best = max(best, value(x[:2], i))
        assert value(V[i], i) == pytest.approx(best, abs=1e-7)


def test_nearest_inside_pixel_map_is_the_exact_transform():
    """The nearest-inside-pixel map kept for the last mask gives what a fresh Euclidean distance
    transform gives (the same distance), inside its box and outside it."""
    from scipy import ndimage

    from charanim_usd.fit.foldover import _nearest_inside

    rng = np.random.default_rng(5)
    mask = np.zeros((120, 90), dtype=bool)
    yy, xx = np.mgrid[:120, :90]
    mask[((yy - 50) / 30.0) ** 2 + ((xx - 40) / 18.0) ** 2 < 1] = True
    mask[70:100, 35:45] = True
    dist = ndimage.distance_transform_edt(~mask)
    row, col = rng.integers(0, 120, 400), rng.integers(0, 90, 400)
    for _ in range(2):  # the first call makes the map, the second reads it
        r, c = _nearest_inside(mask, row, col)
        assert mask[r, c].all()
        np.testing.assert_allclose(np.hypot(r - row, c - col), dist[row, col], atol=1e-9)
    far_row, far_col = np.array([0, 119, 5]), np.array([0, 89, 88])  # outside the grown box
    r, c = _nearest_inside(mask, far_row, far_col)
    np.testing.assert_allclose(np.hypot(r - far_row, c - far_col), dist[far_row, far_col], atol=1e-9)
    changed = mask.copy()
    changed[10:14, 70:74] = True  # a new mask: not the kept map
    r, c = _nearest_inside(changed, np.array([12]), np.array([80]))
    assert changed[r, c].all() and c[0] <= 73 and abs(r[0] - 12) <= 2


def test_a_repair_on_a_region_moves_only_the_region_and_keeps_the_front_faces(monkeypatch):
    """on_region: the fold in the region is lifted, the one outside it and every vertex outside the
    region are left as they were, and the region sees exactly the whole mesh's front-facing
    triangles (its threshold rescaled to the whole mesh's largest triangle)."""
    from charanim_usd.fit import repair
    from charanim_usd.fit.foldover import front_faces, grow_region
    from charanim_usd.fit.repair import on_region

    P, F, idx, boundary = grid(16, 9)
    sizes = []
    on_region(
        lambda r, sub, f, fixed, rel, embed: (sub, sizes.append(len(sub))), P, P, F, boundary, F[:, 0] == 0, 1
    )
    assert sizes == [len(P)]  # a small mesh: the whole of it
    monkeypatch.setattr(repair, "REGION_MIN_POINTS", 0)
    X = P.copy()
    X[idx[4, 3]] += [1.6, 0.3]  # a fold on the left
    X[idx[4, 12]] += [-1.6, 0.3]  # and one on the right
    bad = folded(P, X, F)
    left = bad & (X[F][:, :, 0].mean(axis=1) < 8)
    assert left.any() and (bad & ~left).any()
    seen = {}

    def fn(r_xy, sub, f, fixed, rel, embed):
        seen["whole"] = embed(sub)
        out, remaining, _ = untangle(r_xy, sub, f, fixed, rel=rel)
        return out, remaining

    Y, (remaining,) = on_region(fn, P, X, F, boundary, left, rings=2)
    assert remaining == 0
    np.testing.assert_array_equal(seen["whole"], X)
    now = folded(P, Y, F)
    assert not (now & left).any()
    np.testing.assert_array_equal(now & ~left, bad & ~left)  # the right fold is still there
    region, held = grow_region(F, left, len(P), 2)
    moved = np.any(Y != X, axis=1)
    assert moved.any() and not (moved & held).any()

    # the threshold: with the largest triangle outside the region (a stretched corner) and a
    # threshold above the region's own triangles, the region has no front face, as in the whole mesh
    Q = P.copy()
    Q[idx[0, 15]] += [6.0, -6.0]
    rel = 0.5
    whole = front_faces(Q, F, rel)[0]
    assert not whole[region].any() and whole.any()

    def count(r_xy, sub, f, fixed, r, embed):
        seen["front"] = int(front_faces(r_xy, f, r)[0].sum())
        return sub, 0

    on_region(count, Q, X, F, boundary, left, rings=2, rel=rel)
    assert seen["front"] == 0


def test_region_iou_is_the_whole_mesh_rasterized_again(monkeypatch):
    """_RegionIoU (the still triangles rasterized once, the moving ones per call) gives the IoU of
    rasterizing the whole mesh (the fit's projection_coverage) for moves inside the region, and
    mask_iou is |A and B| / |A or B|."""
    from types import SimpleNamespace

    from charanim_usd.core.raster import mask_iou
    from charanim_usd.fit import repair
    from charanim_usd.fit.pipeline import projection_coverage

    a = np.zeros((4, 5), dtype=bool)
    b = np.zeros((4, 5), dtype=bool)
    a[:2, :3] = True  # 6 pixels
    b[1:3, 1:4] = True  # 6 pixels, 2 shared
    assert mask_iou(a, b) == pytest.approx(2 / 10)
    assert mask_iou(np.zeros_like(a), np.zeros_like(b)) == 0.0

    P, F, idx, boundary = grid(16, 9)
    p2s = np.array([[0.25, 0.0, 0.0], [0.0, -0.25, 0.0], [-2.0, 12.0, 1.0]])  # 4 pixels a cell
    mask = np.zeros((60, 80), dtype=bool)
    mask[8:40, 10:50] = True
    contour = SimpleNamespace(mask=mask, pixel_to_stage=p2s)
    monkeypatch.setattr(repair, "REGION_MIN_POINTS", 0)
    seed = np.zeros(len(F), dtype=bool)
    seed[np.any(idx[2, 6] == F, axis=1)] = True  # where the mask's lower edge crosses the mesh
    rng = np.random.default_rng(3)
    figures = []

    def fn(r_xy, sub, f, fixed, rel, embed):
        assert embed.verts is not None and len(sub) < len(P)  # a region, not the whole mesh
        riou = repair._RegionIoU(F, embed, contour)
        for _ in range(3):
            moved = sub + rng.normal(scale=0.4, size=sub.shape)
            figures.append((riou(moved), projection_coverage(embed(moved), F, mask, p2s)[0]))
        # told which vertices may differ, it rasterizes only their triangles per call: the same figure
        few = rng.choice(len(sub), size=6, replace=False)
        riou = repair._RegionIoU(F, embed, contour, embed.verts[few])
        for _ in range(3):
            moved = sub.copy()
            moved[few] += rng.normal(scale=0.6, size=(6, 2))
            figures.append((riou(moved), projection_coverage(embed(moved), F, mask, p2s)[0]))
        return sub, 0

    repair.on_region(fn, P, P, F, boundary, seed, rings=2)
    got, want = np.array(figures).T
    np.testing.assert_array_equal(got, want)
    assert len(np.unique(want)) > 1  # the moves change the figure


def test_barrier_energy_of_some_components_is_theirs_in_the_whole():
    """_Barrier.energy with ``comps``: the evaluated components' energies, gradient entries and
    Hessian entries are exactly the whole call's; the others' energies are 0."""
    P, F, idx, boundary = grid(12, 6)
    rng = np.random.default_rng(7)
    X = P + rng.normal(scale=0.12, size=P.shape)
    held = np.zeros(len(P), dtype=bool)
    held[boundary] = True
    held[idx[:, 6]] = True  # a held column splits the free vertices into two components
    free = np.flatnonzero(~held)
    T = F[np.any(~held[F], axis=1)]
    comp = (P[T][:, :, 0].mean(axis=1) > 6).astype(np.int64)
    bar = _Barrier(_fatten(P[T], 0.05), X, T, free, comp)
    x = X[free].ravel() + rng.normal(scale=0.01, size=2 * len(free))
    eps = np.full(len(T), 0.2)
    E, g, H = bar.energy(x, eps, 2, derivatives=True)
    for k in (0, 1):
        comps = np.arange(2) == k
        Ek, gk, Hk = bar.energy(x, eps, 2, derivatives=True, comps=comps)
        assert Ek[k] == E[k] and Ek[1 - k] == 0.0
        dofs = np.flatnonzero(comps[bar.vcomp2])
        np.testing.assert_array_equal(gk[dofs], g[dofs])
        np.testing.assert_array_equal(Hk.toarray()[np.ix_(dofs, dofs)], H.toarray()[np.ix_(dofs, dofs)])
        np.testing.assert_array_equal(bar.energy(x, eps, 2, comps=comps), Ek)


def test_pull_towards_stops_where_a_triangle_would_thin_past_the_margin():
    """One interior vertex of a unit grid pulled 3 cells right: its right neighbours' lines stop it
    short of the column x = 4 (every triangle keeps at least the 2% margin of its rest area); a vertex
    pulled half a cell down and left gets there; nothing turns over and the pins stay."""
    P, F, idx, boundary = grid()
    v, w = idx[3, 3], idx[5, 5]
    goal = np.array([P[v] + [3.0, 0.0], P[w] + [-0.5, -0.5]])
    Y, reached = pull_towards(P, P, F, boundary, np.array([v, w]), goal)
    assert reached.tolist() == [False, True]
    np.testing.assert_allclose(Y[w], goal[1])
    assert 3.5 < Y[v, 0] < 4.0 and Y[v, 1] == P[v, 1]  # on its straight path, past half the way
    assert signed_areas(Y, F).min() > 0.0
    np.testing.assert_array_equal(Y[boundary], P[boundary])
    rest = np.setdiff1d(np.arange(len(P)), [v, w])
    np.testing.assert_array_equal(Y[rest], P[rest])


def test_pull_towards_never_adds_a_fold():
    """Random pulls of a folded grid: the folded count never grows, pinned vertices never move."""
    P, F, idx, boundary = grid(9, 8)
    rng = np.random.default_rng(3)
    X = P + rng.normal(scale=0.35, size=P.shape)
    X[boundary] = P[boundary]
    before = int(folded(P, X, F).sum())
    moving = rng.choice(len(P), size=25, replace=False)
    goal = X[moving] + rng.normal(scale=2.0, size=(25, 2))
    Y, reached = pull_towards(P, X, F, boundary, moving, goal)
    assert int(folded(P, Y, F).sum()) <= before
    np.testing.assert_array_equal(Y[boundary], X[boundary])
    assert reached[np.isin(moving, boundary)].all()  # pinned ones count as done, unmoved
    np.testing.assert_allclose(
        Y[moving[reached & ~np.isin(moving, boundary)]], goal[reached & ~np.isin(moving, boundary)]
    )


def test_untangle_stops_when_a_window_of_rounds_lifts_too_few(monkeypatch):
    """With ``window`` w the untangler stops after round w at the earliest when the last w rounds
    took away less than ``progress`` of the folds (here: all of them, which they do not); without it,
    it goes on and ends with no more folds than where the window stopped."""
    from charanim_usd.fit import foldover

    P, F, _, boundary = grid(12, 10)
    X = P + np.random.default_rng(2).normal(scale=0.45, size=P.shape)
    X[boundary] = P[boundary]
    rounds = []
    half_planes = foldover._half_planes
    monkeypatch.setattr(foldover, "_half_planes", lambda *a: rounds.append(1) or half_planes(*a))
    Y, stopped, _ = untangle(P, X, F, boundary, window=3, progress=1.0)
    assert len(rounds) == 3 and stopped > 0
    assert stopped == folded(P, Y, F).sum() <= folded(P, X, F).sum()
    rounds.clear()
    _, full, _ = untangle(P, X, F, boundary)
    assert len(rounds) > 3 and full <= stopped
