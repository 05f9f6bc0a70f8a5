"""Two-step ARAP deformation (charanim_usd.fit.arap), Igarashi, Moscovich and Hughes 2005."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import pytest
from scipy.spatial import ConvexHull

from charanim_usd.errors import FitError
from charanim_usd.fit.arap import ARAPDeformer, coincident_pairs


def grid(nx=12, ny=9):
    xs, ys = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    P = np.c_[xs.ravel(), ys.ravel()]
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    boundary = np.unique(np.r_[idx[0], idx[-1], idx[:, 0], idx[:, -1]])
    return P, F, boundary


def sphere(n, centre=(0.0, 0.0, 0.0), radii=(1.0, 1.0, 1.0), seed=0):
    """Closed triangulated ellipsoid (convex hull of Fibonacci points), 3D points and faces."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    X = np.c_[np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]
    F = ConvexHull(X).simplices
    return X * radii + centre, F


def projected_character():
    """A projected 3D mesh with every hazard: overlapping layers, edge-on triangles, a free
    component (an 'eye' in front), a duplicate vertex, a zero-area and a collapsed triangle."""
    body, Fb = sphere(400, radii=(1.0, 2.0, 0.6))
    eye, Fe = sphere(40, centre=(0.3, 1.2, 0.7), radii=(0.15, 0.15, 0.1))
    V = np.r_[body, eye]
    F = np.r_[Fb, Fe + len(body)]
    n = len(V)
    # a duplicate of a body vertex (in a copy of its triangle) and degenerate triangles
    e0 = Fb[0]
    V = np.r_[V, V[e0[:1]]]
    dup = n
    F = np.r_[F, [[dup, e0[1], e0[2]], [e0[0], e0[0], e0[1]], [dup, e0[0], e0[0]]]]
    # outer ring of the body in projection: silhouette-like constraints (z near 0)
    con = np.flatnonzero(np.abs(body[:, 2]) < 0.12)
    return V, F, con, len(body), len(body) + len(eye)


def similarity(X, s=1.3, th=0.7, t=(2.0, -1.0)):
    R = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
    return s * X @ R + np.asarray(t)


def test_rest_constraints_give_rest_mesh():
    V, F, con, _, _ = projected_character()
    P = V[:, :2]
    arap = ARAPDeformer(P, F, con)
    scale = np.abs(P).max()
    np.testing.assert_allclose(arap.solve(P[con]), P, atol=1e-9 * scale, rtol=0)
    np.testing.assert_allclose(arap.solve_similarity(P[con]), P, atol=1e-9 * scale, rtol=0)


def test_similarity_exact_in_step1_and_rigid_exact_in_step2():
    V, F, con, nbody, _ = projected_character()
    P = V[:, :2]
    arap = ARAPDeformer(P, F, con)
    assert not arap.anchored[nbody : nbody + 40].any()  # the eye is a free component
    T = similarity(P)
    np.testing.assert_allclose(arap.solve_similarity(T[con]), T, atol=1e-8)
    Rg = similarity(P, s=1.0, th=-2.1, t=(0.5, 3.0))
    np.testing.assert_allclose(arap.solve(Rg[con]), Rg, atol=1e-8)
    np.testing.assert_allclose(arap.solve(P[con] + [4.0, -7.0]), P + [4.0, -7.0], atol=1e-9)
    # step 2 removes the scale that step 1 keeps: a uniform scale of the constraints does not scale
    # the interior as much in step 2 (interior edges keep their rest length as far as possible)
    S = 1.5 * P
    out2 = arap.solve(S[con])
    body = np.setdiff1d(np.arange(nbody), con)
    assert np.abs(out2[body] - S[body]).max() > 1e-3


def test_single_triangle_by_hand():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    arap = ARAPDeformer(P, [[0, 1, 2]], [0, 1])
    q = np.array([[0.0, 0.0], [2.0, 0.0]])
    # step 1: the similarity fixed by two vertices, v2 = v0 + i (v1 - v0) = (0, 2)
    np.testing.assert_allclose(arap.solve_similarity(q)[2], [0.0, 2.0], atol=1e-12)
    # step 2: rotation of the fit is the identity, edges (v1->v2) = (-1, 1), (v2->v0) = (0, -1):
    # v2 = ((v1 + (-1, 1)) + (v0 + (0, 1))) / 2 = (0.5, 1)
    np.testing.assert_allclose(arap.solve(q)[2], [0.5, 1.0], atol=1e-7)
    np.testing.assert_array_equal(arap.solve(q)[:2], q)


def _dense_reference(P, F, con, q):
    """The paper's uniform energies, built triangle by triangle and solved with lstsq."""
    n = len(P)
    free = np.setdiff1d(np.arange(n), con)
    rows = []
    rot90 = np.array([[0.0, -1.0], [1.0, 0.0]])
    for tri in F:
        for k in range(3):
            i0, i1, i2 = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            e = P[i1] - P[i0]
            d = P[i2] - P[i0]
            x = d @ e / (e @ e)
            y = d @ (rot90 @ e) / (e @ e)
            M = x * np.eye(2) + y * rot90  # v2 - v0 = M (v1 - v0)
            blk = np.zeros((2, 2 * n))
            for idx, C in ((i2, np.eye(2)), (i0, M - np.eye(2)), (i1, -M)):
                blk[:, [idx, n + idx]] += C
            rows.append(blk)
    A = np.vstack(rows)
    fc = np.r_[free, n + free]
    cc = np.r_[con, n + np.asarray(con)]
    sol = np.linalg.lstsq(A[:, fc], -A[:, cc] @ np.r_[q[:, 0], q[:, 1]], rcond=None)[0]
    v1 = np.zeros((n, 2))
    v1[con] = q
    v1[free] = np.c_[sol[: len(free)], sol[len(free) :]]
    # step 2
    E, T = [], []
    for tri in F:
        p = P[tri] - P[tri].mean(0)
        w = v1[tri] - v1[tri].mean(0)
        H = p.T @ w
        U, _, Vt = np.linalg.svd(H)
        R = (U @ Vt).T
        if np.linalg.det(R) < 0:  # 2D Procrustes rotation (no reflection)
            Vt[-1] *= -1
            R = (U @ Vt).T
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            row = np.zeros(n)
            row[b], row[a] = 1.0, -1.0
            E.append(row)
            T.append(R @ (P[b] - P[a]))
    E, T = np.array(E), np.array(T)
    v2 = np.zeros((n, 2))
    v2[con] = q
    v2[free] = np.linalg.lstsq(E[:, free], T - E[:, con] @ q, rcond=None)[0]
    return v1, v2


def test_matches_dense_textbook_energy():
    P, F, bd = grid(7, 6)
    rng = np.random.default_rng(1)
    P = P + rng.normal(scale=0.15, size=P.shape)  # irregular but valid triangles
    con = np.r_[bd[::2], 17]  # boundary and one interior handle
    q = P[con] + rng.normal(scale=0.8, size=(len(con), 2))
    arap = ARAPDeformer(P, F, con, weighting="uniform")
    v1, v2 = _dense_reference(P, F, con, q)
    np.testing.assert_allclose(arap.solve_similarity(q), v1, atol=1e-6)
    np.testing.assert_allclose(arap.solve(q), v2, atol=1e-6)


def test_degenerate_duplicate_and_free_pieces_are_finite():
    V, F, con, nbody, neye = projected_character()
    P = V[:, :2]
    # a fully collapsed triangle, an isolated vertex and a piece hanging on one constrained vertex
    P = np.r_[P, [[5.0, 5.0]], [[5.0, 5.0], [6.0, 5.0]]]
    n0 = len(V)
    c0 = int(con[0])
    F = np.r_[F, [[0, 0, 0], [c0, n0 + 1, n0 + 2]]]
    arap = ARAPDeformer(P, F, con)
    assert arap.skipped_terms > 0
    rng = np.random.default_rng(5)
    q = P[con] * [1.4, 0.8] + rng.normal(scale=0.05, size=(len(con), 2))
    out = arap.solve(q)
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(out[con], q)
    # the duplicate vertex stays attached near its twin (only a copy of the twin's triangle holds
    # it, which cannot follow the anisotropic stretch as the twin's whole fan does)
    twin = F[0, 0]
    assert np.linalg.norm(out[n0 - 1] - out[twin]) < 0.3 * np.linalg.norm(out[F[0, 1]] - out[twin])
    # the free eye moved by a similarity: its shape is kept up to scale
    eye = np.arange(nbody, neye)
    d_rest = np.linalg.norm(P[eye] - P[eye].mean(0), axis=1)
    d_out = np.linalg.norm(out[eye] - out[eye].mean(0), axis=1)
    np.testing.assert_allclose(d_out / d_out.mean(), d_rest / d_rest.mean(), atol=1e-9)
    # and it stays near the part of the body it sits on
    near = np.argsort(np.linalg.norm(P[:nbody] - P[eye].mean(0), axis=1))[:8]
    moved_body = (out[near] - P[near]).mean(0)
    moved_eye = (out[eye] - P[eye]).mean(0)
    assert np.linalg.norm(moved_eye - moved_body) < 0.1


def test_links_weld_split_vertices():
    P, F, bd = grid(6, 5)
    # split the grid into two meshes along the column x = 2 (duplicate that column's vertices)
    n = len(P)
    col = np.flatnonzero(P[:, 0] == 2)
    remap = np.arange(n)
    remap[col] = n + np.arange(len(col))
    P2 = np.r_[P, P[col]]
    F2 = F.copy()
    right = (P[F].mean(1)[:, 0] > 2)[:, None] & np.isin(F, col)
    F2[right] = remap[F[right]]
    left = np.flatnonzero(P[:, 0] == 0)
    pairs = coincident_pairs(P2, tol=1e-9)
    assert len(pairs) == len(col)
    arap = ARAPDeformer(P2, F2, left, links=pairs)
    assert arap.anchored.all()
    Rg = similarity(P2, s=1.0, th=0.4)
    np.testing.assert_allclose(arap.solve(Rg[left]), Rg, atol=1e-8)
    out = arap.solve(P2[left] * [1.0, 1.3])
    # a stiff spring, not a hard weld: the twins stay within 1e-3 of the size of the deformation
    np.testing.assert_allclose(out[pairs[:, 0]], out[pairs[:, 1]], atol=1e-3)
    assert np.abs(out - P2).max() > 0.5


def test_resolve_equals_fresh_factorization():
    V, F, con, _, _ = projected_character()
    P = V[:, :2]
    arap = ARAPDeformer(P, F, con)
    rng = np.random.default_rng(9)
    qs = [P[con] + rng.normal(scale=0.1, size=(len(con), 2)) for _ in range(3)]
    first = [arap.solve(q) for q in qs]
    again = [arap.solve(q) for q in qs[::-1]][::-1]
    for a, b, q in zip(first, again, qs):
        np.testing.assert_array_equal(a, b)
        fresh = ARAPDeformer(P, F, con).solve(q)
        np.testing.assert_allclose(a, fresh, atol=1e-12)


def test_single_constraint_is_translation():
    P, F, _ = grid(5, 5)
    arap = ARAPDeformer(P, F, [12])
    out = arap.solve([[P[12, 0] + 3.0, P[12, 1] - 1.0]])
    # rotation and scale are held only by the 1e-8 Tikhonov term here: exact to ~1e-8
    np.testing.assert_allclose(out, P + [3.0, -1.0], atol=1e-7)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(constrained=[]), "no constrained vertex"),
        (dict(constrained=[1, 1]), "listed twice"),
        (dict(constrained=[0, 99]), "outside"),
        (dict(faces=[[0, 1, 99]]), "outside"),
        (dict(faces=[[0, 1]]), r"\(m, 3\)"),
        (dict(vertices_xy=np.full((9, 2), np.nan)), "NaN"),
        (dict(weighting="cotan"), "weighting"),
    ],
)
def test_bad_input_refused(kwargs, match):
    P, F, bd = grid(3, 3)
    args = dict(vertices_xy=P, faces=F, constrained=bd)
    args.update(kwargs)
    with pytest.raises(FitError, match=match):
        ARAPDeformer(**args)


def test_bad_constraint_positions_refused():
    P, F, bd = grid(3, 3)
    arap = ARAPDeformer(P, F, bd)
    with pytest.raises(FitError, match="shape"):
        arap.solve(P[bd][:-1])
    with pytest.raises(FitError, match="NaN"):
        arap.solve(np.full((len(bd), 2), np.inf))


def test_factored_systems_are_hermitian_and_solved_to_rounding():
    """Step 1's system is the complex Hermitian one (n_free unknowns x + i y), step 2's the real one;
    the CHOLMOD factors solve both to rounding (residual against the matrices themselves)."""
    P, F, bd = grid(9, 8)
    rng = np.random.default_rng(2)
    P = P + rng.normal(scale=0.1, size=P.shape)
    arap = ARAPDeformer(P, F, bd)
    G1, G2 = arap.matrices
    nf = arap.n_free
    assert G1.shape == (nf, nf) and np.iscomplexobj(G1.data) and G2.shape == (nf, nf)
    assert abs(G1 - G1.conj().T).max() < 1e-12 * abs(G1).max()
    assert abs(G2 - G2.T).max() < 1e-12 * abs(G2).max()
    b1 = rng.normal(size=nf) + 1j * rng.normal(size=nf)
    b2 = rng.normal(size=(nf, 2))
    assert np.abs(G1 @ arap._chol1(b1) - b1).max() < 1e-9 * np.abs(b1).max()
    assert np.abs(G2 @ arap._chol2(b2) - b2).max() < 1e-9 * np.abs(b2).max()


def test_factor_takes_a_hermitian_matrix_with_rounding_in_its_diagonal():
    """A Hermitian positive definite matrix formed as P^H G P carries imaginary parts of rounding size
    on its diagonal; the factorization drops them (CHOLMOD's simplicial kernel refuses them) and solves."""
    from charanim_usd.fit.arap import _factor

    rng = np.random.default_rng(4)
    n = 40
    B = sp.random(3 * n, n, density=0.2, random_state=5) + 1j * sp.random(
        3 * n, n, density=0.2, random_state=6
    )
    G = sp.csc_matrix(B.conj().T @ B + sp.identity(n))
    noisy = sp.csc_matrix(G + sp.diags(1j * 1e-13 * rng.standard_normal(n)))
    b = rng.normal(size=n) + 1j * rng.normal(size=n)
    x = _factor(noisy, "test")(b)
    assert np.abs(G @ x - b).max() < 1e-9 * np.abs(b).max()


def test_factor_falls_back_to_lu_where_cholesky_refuses():
    """A symmetric matrix that is not positive definite (what rounding can make of a nearly singular
    system) is still factored and solved, exactly on a hand-computed diagonal case."""
    from charanim_usd.fit.arap import _factor

    A = sp.csc_matrix(np.array([[2.0, 0.0, 0.0], [0.0, -1e-14, 0.0], [0.0, 0.0, 4.0]]))
    x = _factor(A, "test")(np.array([2.0, 1e-14, 8.0]))
    np.testing.assert_allclose(x, [1.0, -1.0, 2.0], rtol=1e-12)
    with pytest.raises(FitError):
        _factor(sp.csc_matrix((3, 3)), "test")  # exactly singular: no factor at all


def test_superlu_and_cholmod_solve_the_same_systems():
    """SuperLU (always there) and CHOLMOD (the ``fast`` extra) factor the same step-1 and step-2 systems:
    SuperLU alone keeps the rest mesh under rest constraints and a rigid motion exact; a non-rigid
    deformation of the hazardous projected character agrees between the two to rounding; an unknown
    solver name is refused."""
    from charanim_usd.fit.arap import cholmod_available

    V, F, con, _, _ = projected_character()
    P = V[:, :2]
    scale = np.abs(P).max()
    with pytest.raises(FitError, match="unknown solver"):
        ARAPDeformer(P, F, con, solver="umfpack")
    lu = ARAPDeformer(P, F, con, solver="superlu")
    np.testing.assert_allclose(lu.solve(P[con]), P, atol=1e-9 * scale, rtol=0)
    Rg = similarity(P, s=1.0, th=-2.1, t=(0.5, 3.0))
    np.testing.assert_allclose(lu.solve(Rg[con]), Rg, atol=1e-8)
    rng = np.random.default_rng(3)
    targets = P[con] * [1.2, 0.8] + rng.normal(scale=0.05, size=(len(con), 2))
    out_lu = lu.solve(targets)
    assert np.abs(out_lu - P).max() > 0.05  # a real deformation, not the rest mesh
    if not cholmod_available():
        pytest.skip("scikit-sparse (the 'fast' extra) is not installed: no CHOLMOD to compare with")
    ch = ARAPDeformer(P, F, con, solver="cholmod")
    np.testing.assert_allclose(ch.solve(targets), out_lu, atol=1e-8 * scale, rtol=0)
    np.testing.assert_allclose(ch.solve_similarity(targets), lu.solve_similarity(targets), atol=1e-8 * scale)
