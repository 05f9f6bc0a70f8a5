"""As-rigid-as-possible deformation of the projected template mesh (two-step closed form).

Follows T. Igarashi, T. Moscovich, J. F. Hughes, "As-rigid-as-possible shape manipulation",
ACM SIGGRAPH 2005, sections 4.1-4.2 (the two-step closed-form method):

* **Step 1, similarity transformation.** For every triangle and every choice of base edge
  (v0, v1), the third vertex has local coordinates z = x + i*y with
  ``v2 - v0 = z * (v1 - v0)`` (complex notation, i = 90 degree rotation). The quadratic error
  ``E1 = sum |v2' - v0' - z (v1' - v0')|^2`` is minimized with the constrained vertices eliminated
  (moved to the right-hand side), so the matrix depends only on the rest mesh and on WHICH
  vertices are constrained; it is factored once.
* **Step 2, scale adjustment.** Each triangle of the rest mesh is fitted to its step-1 image by a
  rotation (the similarity fit of the paper scaled back to the original size; in 2D the
  Procrustes rotation ``R = z/|z|`` with ``z = sum conj(p_c) q_c``, vectorized over all
  triangles), then the edge error ``E2 = sum |(v_j'' - v_i'') - R_t (v_j - v_i)|^2`` is minimized,
  again with the constrained vertices eliminated. x and y decouple and share one matrix,
  factored once.

A new set of constraint positions is then two back-substitutions and the vectorized rotation fit
(:meth:`ARAPDeformer.solve`). Factorization: CHOLMOD (SuiteSparse, through scikit-sparse), simplicial
LDL^T with the AMD fill-reducing ordering; step 1's Hermitian matrix is factored in complex form (n_free
unknowns), step 2's real one once for x and y (SuperLU where CHOLMOD finds a matrix not positive
definite in rounding: a nearly singular system). Measured on the bundled template and its subdivisions
(``bench/bench_arap.py``, same run): against SuperLU (``MMD_AT_PLUS_A``, symmetric mode, step 1 in its
real form) the factorization is 5-7x faster and the back-substitutions 2-5x faster at 16k-64k points;
CHOLMOD's supernodal mode factors and solves (dense BLAS on small supernodes) up to 2x slower than the
simplicial one on these meshes; METIS and nested dissection give 7% more fill than AMD at 16k points and
17% less at 256k, but factor 1.6-2x slower there.

The input is a 3D template mesh projected to x-y, not a clean 2D mesh. How each hazard is handled:

* **Overlapping layers** (front and back project onto each other): nothing special is needed;
  the energies are sums over triangles and never assume a planar embedding. Triangles whose
  projection is flipped (back faces) have local coordinates with y < 0, which is just as valid.
* **Degenerate triangles** (side triangles seen edge-on, zero area, repeated vertices):
  with the default ``weighting='quality'`` each triangle is weighted by its shape quality
  ``q = 4*sqrt(3)*area / (l0^2 + l1^2 + l2^2)`` (1 for equilateral, 0 for degenerate), floored at
  ``QUALITY_FLOOR`` so that sliver triangles still keep their vertices attached (a tiny
  regularizer rather than a dropped term), and each step-1 term is divided by ``1 + |z|^2``,
  which keeps a short base edge (large |z|) from amplifying errors. A step-1 term whose base
  edge has (numerically) zero length has no local coordinates and is skipped; the step-2 terms
  of such a triangle remain (its zero-length edges keep the coincident vertices together). A
  triangle whose step-1 image is degenerate gets the identity rotation in step 2.
  Both weightings keep the energies invariant under similarity transforms of the rest mesh.
* **Rank deficiency that survives the above** (a vertex whose step-1 terms were all skipped, a
  piece joined to the rest by a single vertex, a component with only one constrained vertex, all
  of which leave step 1 with a rotation/scale null space): a Tikhonov term of relative weight
  ``TIKHONOV`` (1e-8 of the mean diagonal) pulls every free vertex, in step 1, towards the rest
  mesh mapped by the similarity that best fits the constrained vertices (rest -> target), and in
  step 2 towards its step-1 position. Both systems are therefore strictly positive definite;
  the term vanishes for similarity motions of the constraints (so those stay exact) and biases a
  well-constrained solution by about 1e-8 relative.
* **Components with no constrained vertex** (eyes, accessories, other meshes; connectivity
  through the triangles and the optional ``links``): they are left out of both systems and
  follow their surroundings: each is moved by the similarity transform (translation, rotation,
  uniform scale; least squares, 2D Procrustes) that best maps the rest positions of the
  constrained-component vertices nearest to it (``NEIGHBOURS`` nearest in 2D rest position per
  vertex) to their solved positions. Isolated vertices (in no triangle) are handled the same way.
* **Duplicate vertices**: coincident vertices in the same component are harmless (their shared
  triangles keep them together); the same 3D point split over several meshes or UV seams can be
  welded with ``links``: pairs kept together by a stiff spring (``LINK_WEIGHT`` times the mean
  triangle weight) in both steps, target offset = the rest offset, which is 0 for coincident
  pairs (see :func:`coincident_pairs`; for non-coincident pairs the term is translation- but not
  rotation-invariant).
* No constrained vertex at all is refused (:class:`~charanim_usd.errors.FitError`); a solve that
  is not finite raises FitError rather than returning NaN.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

try:  # the 'fast' extra: CHOLMOD through scikit-sparse, built against the system's SuiteSparse
    from sksparse.cholmod import CholmodError, CholmodNotPositiveDefiniteError, cholesky
except ImportError:  # pragma: no cover - depends on the installation
    cholesky = None

from charanim_usd.errors import FitError

log = logging.getLogger(__name__)

__all__ = [
    "ARAPDeformer",
    "coincident_pairs",
    "cholmod_available",
    "SOLVERS",
    "QUALITY_FLOOR",
    "TIKHONOV",
    "NEIGHBOURS",
    "LINK_WEIGHT",
]

QUALITY_FLOOR = 1e-3
TIKHONOV = 1e-8
NEIGHBOURS = 4
LINK_WEIGHT = 1e3  # relative to the mean triangle weight
_EDGE_TOL = 1e-12  # relative to the mesh's bounding-box diagonal


#: The factorizations ``ARAPDeformer(solver=...)`` can ask for: ``'auto'`` is CHOLMOD where scikit-sparse
#: is installed (the ``fast`` extra), SuperLU otherwise.
SOLVERS = ("auto", "cholmod", "superlu")


def cholmod_available() -> bool:
    """Whether CHOLMOD (scikit-sparse, the ``fast`` extra) can be imported here."""
    return cholesky is not None


def _factor(matrix: sp.spmatrix, what: str, solver: str = "auto"):
    """Factor a symmetric or Hermitian positive definite matrix; the returned callable solves
    ``factor(b)`` for (n,) or (n, r) right-hand sides.

    CHOLMOD (simplicial LDL^T, AMD ordering) where available and ``solver`` is not ``'superlu'``; SuperLU
    (``MMD_AT_PLUS_A``, symmetric mode) otherwise, and for a matrix CHOLMOD finds not positive definite
    in rounding."""
    if solver not in SOLVERS:
        raise FitError(f"ARAP: unknown solver {solver!r} (one of {', '.join(SOLVERS)})")
    if solver == "cholmod" and cholesky is None:
        raise FitError("ARAP: solver 'cholmod' needs scikit-sparse (pip install 'charanim_usd[fast]')")
    A = sp.csc_matrix(matrix)
    if solver == "superlu" or cholesky is None:
        return _superlu(A, what)
    if np.iscomplexobj(A.data):
        # a Hermitian matrix's diagonal is real; CHOLMOD's simplicial complex kernel refuses as "not
        # positive definite" one whose diagonal carries rounding-level imaginary parts (measured on a
        # Galerkin product P^H G P), so they are dropped
        A = sp.csc_matrix(A - sp.diags(1j * A.diagonal().imag))
    A.sort_indices()
    try:
        return cholesky(A, mode="simplicial", ordering_method="amd")
    except CholmodNotPositiveDefiniteError:
        # positive definite in exact arithmetic (the Tikhonov term), not in rounding: a nearly singular
        # system (slivers, weakly attached pieces); LU factors it without asking for definiteness
        log.debug("ARAP %s matrix: CHOLMOD found it not positive definite; factoring with SuperLU", what)
    except CholmodError as exc:  # out of memory, too large
        raise FitError(f"ARAP {what} matrix could not be factored: {exc}") from exc
    return _superlu(A, what)


def _superlu(A: sp.csc_matrix, what: str):
    """SuperLU's solve of ``A`` (symmetric mode: diagonal pivots, the ordering of ``A + A^T``)."""
    try:
        lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    except RuntimeError as exc:  # "Factor is exactly singular"
        raise FitError(f"ARAP {what} matrix could not be factored: {exc}") from exc
    return lu.solve


def _similarity(p: np.ndarray, q: np.ndarray, groups: np.ndarray | None = None, ngroups: int = 1):
    """Least-squares 2D similarity q ~ cq + z (p - cp) per group (complex arrays).

    Returns (cp, cq, z), each (ngroups,) complex; z = 1 where the p points of a group coincide.
    """
    if groups is None:
        groups = np.zeros(p.shape[0], dtype=np.int64)
    cnt = np.bincount(groups, minlength=ngroups).astype(np.float64)
    cnt = np.maximum(cnt, 1.0)

    def gsum(x):
        return np.bincount(groups, x.real, ngroups) + 1j * np.bincount(groups, x.imag, ngroups)

    cp = gsum(p) / cnt
    cq = gsum(q) / cnt
    pc = p - cp[groups]
    qc = q - cq[groups]
    num = gsum(np.conj(pc) * qc)
    den = np.bincount(groups, (pc * np.conj(pc)).real, ngroups)
    scale = np.maximum(den.max(initial=0.0), 1e-300)
    ok = den > 1e-24 * scale
    z = np.where(ok, num / np.where(ok, den, 1.0), 1.0 + 0j)
    return cp, cq, z


def _triangle_weights(Pz: np.ndarray, Fa: np.ndarray, weighting: str) -> np.ndarray:
    """(m,) weights of the triangles ``Fa`` (m, 3) on the complex points ``Pz``: shape quality floored at
    ``QUALITY_FLOOR`` for 'quality', ones for 'uniform'."""
    if weighting != "quality":
        return np.ones(Fa.shape[0])
    a, b, c = Pz[Fa[:, 0]], Pz[Fa[:, 1]], Pz[Fa[:, 2]]
    area2 = np.abs(((b - a) * np.conj(c - a)).imag)  # twice the area
    l2 = np.abs(b - a) ** 2 + np.abs(c - b) ** 2 + np.abs(a - c) ** 2
    q = np.divide(2.0 * np.sqrt(3.0) * area2, l2, out=np.zeros_like(l2), where=l2 > 0)
    return np.maximum(q, QUALITY_FLOOR)


def coincident_pairs(points, tol: float = 0.0) -> np.ndarray:
    """Pairs of vertices at the same position (for the ``links`` of :class:`ARAPDeformer`).

    Parameters
    ----------
    points : (n, d) array_like of float
        Vertex positions, typically the 3D points of all meshes concatenated (so that front and
        back vertices that only coincide in the 2D projection are NOT linked).
    tol : float
        Distance below which two vertices count as one.

    Returns
    -------
    pairs : (L, 2) ndarray of int
        Each pair once, ``i < j``.
    """
    points = np.asarray(points, dtype=np.float64)
    pairs = cKDTree(points).query_pairs(r=max(float(tol), 0.0), output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


class ARAPDeformer:
    """Two-step as-rigid-as-possible deformation with hard positional constraints.

    Igarashi, Moscovich and Hughes 2005 (see the module docstring for the method and for how a
    projected 3D mesh's degeneracies are handled). Both systems are built and factored here;
    :meth:`solve` is back-substitution only.

    Parameters
    ----------
    vertices_xy : (n, 2) array_like of float
        Rest positions (the template's front-view x-y).
    faces : (m, 3) array_like of int
        Triangles (any orientation, may be degenerate).
    constrained : (k,) array_like of int
        Indices of the constrained (handle) vertices, distinct, k >= 1.
    links : (L, 2) array_like of int, optional
        Pairs of vertices to keep together (e.g. :func:`coincident_pairs` of the 3D points).
    weighting : {'quality', 'uniform'}
        'quality' (default) weights triangles by shape quality and normalizes step-1 terms (robust
        on projected meshes); 'uniform' is the paper's unweighted energy.
    solver : {'auto', 'cholmod', 'superlu'}
        The factorization (:data:`SOLVERS`): 'auto' (default) is CHOLMOD where scikit-sparse is
        installed, SuperLU otherwise; both solve the same systems to rounding.

    Raises
    ------
    FitError
        Malformed arrays, indices out of range, repeated or no constrained vertices, or a
        factorization failure.

    Attributes
    ----------
    n_vertices, n_free : int
        Vertex count; unknowns per coordinate (vertices of constrained components that are not
        constrained).
    components : (n,) ndarray of int
        Connected component of every vertex.
    anchored : (n,) ndarray of bool
        Vertex belongs to a component with at least one constrained vertex.
    skipped_terms : int
        Step-1 terms skipped for a zero-length base edge.
    matrices : tuple of scipy.sparse matrices
        (G1 (n_free, n_free) complex Hermitian, G2 (n_free, n_free) real): the factored systems of
        step 1 (unknowns x + i y) and step 2 (shared by x and y); empty if n_free == 0.
    timings : dict
        Seconds spent in the constructor: ``{'build': ..., 'factor': ...}``.
    """

    def __init__(
        self, vertices_xy, faces, constrained, links=None, weighting: str = "quality", solver: str = "auto"
    ):
        t0 = time.perf_counter()
        if solver not in SOLVERS:
            raise FitError(f"ARAP: unknown solver {solver!r} (one of {', '.join(SOLVERS)})")
        P, F, C, Lk = self._inputs(vertices_xy, faces, constrained, links, weighting)
        self.n_vertices = P.shape[0]
        self.constrained = C
        self.rest = P
        self._Pc = P[:, 0] + 1j * P[:, 1]
        span = P.max(axis=0) - P.min(axis=0)
        diag = float(np.hypot(*span)) or 1.0
        free = self._components(F, C, Lk)
        Fa = F[self.anchored[F[:, 0]]]  # a triangle lies wholly in one component
        self._faces = Fa
        wt = _triangle_weights(self._Pc, Fa, weighting)
        wl = np.sqrt(LINK_WEIGHT * (float(wt.mean()) if wt.size else 1.0))
        M1f, M1c, M1fH = self._similarity_terms(Fa, wt, Lk, wl, free, diag, weighting)
        Df, Dc = self._edge_terms(Fa, wt, Lk, wl, free)
        t1, t2 = self._factor_systems(M1f, M1c, M1fH, Df, Dc, solver)
        self._loose_neighbours(P)
        self.timings = {"build": (t1 - t0) + (time.perf_counter() - t2), "factor": t2 - t1}

    @classmethod
    def _inputs(cls, vertices_xy, faces, constrained, links, weighting):
        """The checked inputs: points (n, 2), faces (m, 3), constrained (k,), links (L, 2)."""
        P = np.asarray(vertices_xy, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] == 0:
            raise FitError(f"ARAP: vertices must be a non-empty (n, 2) array, got shape {P.shape}")
        if not np.all(np.isfinite(P)):
            raise FitError("ARAP: vertex positions contain NaN or inf")
        n = P.shape[0]
        F = cls._index_array(faces, n, "faces", 3)
        C = cls._index_array(constrained, n, "constrained", None)
        if C.size == 0:
            raise FitError("ARAP: no constrained vertex (the deformation would be undetermined)")
        uniq, counts = np.unique(C, return_counts=True)
        if np.any(counts > 1):
            raise FitError(f"ARAP: constrained vertex {int(uniq[counts > 1][0])} is listed twice")
        Lk = np.zeros((0, 2), np.int64) if links is None else cls._index_array(links, n, "links", 2)
        if weighting not in ("quality", "uniform"):
            raise FitError(f"ARAP: weighting must be 'quality' or 'uniform', got {weighting!r}")
        return P, F, C, Lk

    def _components(self, F, C, Lk) -> np.ndarray:
        """Connected components (triangle connectivity plus links) and which are anchored by a
        constrained vertex; returns the free vertices (the unknowns)."""
        n = self.n_vertices
        ei = np.concatenate([F[:, 0], F[:, 1], F[:, 2], Lk[:, 0]])
        ej = np.concatenate([F[:, 1], F[:, 2], F[:, 0], Lk[:, 1]])
        adj = sp.coo_matrix((np.ones(ei.size), (ei, ej)), shape=(n, n))
        ncomp, labels = connected_components(adj, directed=False)
        is_con = np.zeros(n, dtype=bool)
        is_con[C] = True
        comp_anchored = np.bincount(labels[C], minlength=ncomp) > 0
        self.components = labels
        self.anchored = comp_anchored[labels]
        free = np.flatnonzero(self.anchored & ~is_con)
        self.n_free = free.size
        self._free = free
        return free

    def _similarity_terms(self, Fa, wt, Lk, wl, free, diag, weighting):
        """Step 1's energy as a complex matrix with one row per term; returns its free and constrained
        columns and the free columns' conjugate transpose."""
        # The residual v2' - v0' - z (v1' - v0') is complex-linear in the complex vertex positions
        # x + i y, so E1 = |M v|^2 with a complex M (one row per term) and the normal equations
        # are one Hermitian positive definite system G of n_free complex unknowns, factored as it
        # is (CHOLMOD's complex kernels: a quarter of the real form's fill in half the memory).
        Pz = self._Pc
        rows, cols, vals = [], [], []
        nrow = 0
        skipped = 0
        for k in range(3):
            i0, i1, i2 = Fa[:, k], Fa[:, (k + 1) % 3], Fa[:, (k + 2) % 3]
            e = Pz[i1] - Pz[i0]
            ok = np.abs(e) > _EDGE_TOL * diag
            skipped += int((~ok).sum())
            i0, i1, i2, e = i0[ok], i1[ok], i2[ok], e[ok]
            z = (Pz[i2] - Pz[i0]) / e
            w = wt[ok]
            if weighting == "quality":
                w = w / (1.0 + np.abs(z) ** 2)
            sw = np.sqrt(w)
            r = nrow + np.arange(z.size)
            nrow += z.size
            rows += [r, r, r]
            cols += [i0, i1, i2]
            vals += [(z - 1.0) * sw, -z * sw, sw.astype(np.complex128)]
        # links: (v_i - v_j) = (p_i - p_j)
        r = nrow + np.arange(Lk.shape[0])
        nrow += Lk.shape[0]
        rows += [r, r]
        cols += [Lk[:, 0], Lk[:, 1]]
        vals += [np.full(r.size, wl, np.complex128), np.full(r.size, -wl, np.complex128)]
        self.skipped_terms = skipped
        M1 = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(nrow, self.n_vertices),
        )
        M1f, M1c = M1[:, free], M1[:, self.constrained]
        M1fH = sp.csr_matrix(M1f.conj().T)
        # link rows carry a constant right-hand side: the rest offsets
        self._link_rhs1 = None
        if Lk.shape[0]:
            off = np.zeros(nrow, dtype=np.complex128)
            off[nrow - Lk.shape[0] :] = wl * (Pz[Lk[:, 0]] - Pz[Lk[:, 1]])
            self._link_rhs1 = M1fH @ off
        return M1f, M1c, M1fH

    def _edge_terms(self, Fa, wt, Lk, wl, free):
        """Step 2's edge energy: the weighted edge-difference matrix's free and constrained columns, and
        the rest edges its targets rotate."""
        Pz = self._Pc
        ea = np.concatenate([Fa[:, 0], Fa[:, 1], Fa[:, 2], Lk[:, 0]])
        eb = np.concatenate([Fa[:, 1], Fa[:, 2], Fa[:, 0], Lk[:, 1]])
        w2 = np.concatenate([wt, wt, wt, np.full(Lk.shape[0], wl**2)])
        sw2 = np.sqrt(w2)
        ne = ea.size
        r = np.arange(ne)
        D = sp.csc_matrix(
            (np.concatenate([sw2, -sw2]), (np.concatenate([r, r]), np.concatenate([eb, ea]))),
            shape=(ne, self.n_vertices),
        )
        Df, Dc = D[:, free], D[:, self.constrained]
        # Per solve, step 2 needs every triangle's rotation R_t = z_t / |z_t| with z_t = sum_c
        # conj(p_c) q_c (centred rest corners p_c, step-1 positions q_c): z = Rz @ q, one complex
        # sparse product (3 non-zeros a row). Its right-hand side Df^T (sw2 * R_t e) (e the rest edges)
        # is linear in the rotations: Wz @ R (complex, 3 non-zeros a column), plus the links' constant
        # term; both matrices are formed here so that a solve is two sparse products and the solve.
        m = Fa.shape[0]
        p3 = Pz[Fa]
        centred = p3 - p3.sum(axis=1, keepdims=True) / 3.0
        tri = np.repeat(np.arange(m), 3)
        self._Rz = sp.csr_matrix((np.conj(centred).ravel(), (tri, Fa.ravel())), shape=(m, self.n_vertices))
        edges = Pz[eb] - Pz[ea]
        W2 = sp.csr_matrix(Df.T @ sp.diags(sw2))
        tile = sp.csr_matrix(
            (edges[: 3 * m], (np.arange(3 * m), np.tile(np.arange(m), 3))), shape=(ne, m), dtype=np.complex128
        )
        self._Wz = sp.csr_matrix(W2 @ tile)
        self._link_rhs2 = W2[:, 3 * m :] @ edges[3 * m :]
        return Df, Dc

    def _factor_systems(self, M1f, M1c, M1fH, Df, Dc, solver):
        """Both normal-equation systems with their Tikhonov terms, factored; returns the clock before
        and after the factorizations."""
        nf = self.n_free
        self._chol1 = self._chol2 = None
        if not nf:
            self.matrices = ()
            t = time.perf_counter()
            return t, t
        G1 = sp.csc_matrix(M1fH @ M1f)
        self._eps1 = TIKHONOV * float(np.mean(G1.diagonal().real)) or TIKHONOV
        G1 = G1 + self._eps1 * sp.identity(nf, format="csc")
        self._B1 = sp.csr_matrix(M1fH @ M1c)
        G2 = sp.csc_matrix(Df.T @ Df)
        self._eps2 = TIKHONOV * float(np.mean(G2.diagonal())) or TIKHONOV
        G2 = G2 + self._eps2 * sp.identity(nf, format="csc")
        self._B2 = sp.csr_matrix(Df.T @ Dc)
        self.matrices = (G1, G2)
        t1 = time.perf_counter()
        self._chol1 = _factor(G1, "step 1 (similarity)", solver)
        self._chol2 = _factor(G2, "step 2 (scale adjustment)", solver)
        return t1, time.perf_counter()

    def _loose_neighbours(self, P) -> None:
        """For the components without a constrained vertex: their vertices' nearest anchored vertices
        (``NEIGHBOURS`` each, by rest position), grouped per component."""
        loose = np.flatnonzero(~self.anchored)
        self._loose = loose
        if not loose.size:
            return
        anch_idx = np.flatnonzero(self.anchored)
        kq = min(NEIGHBOURS, anch_idx.size)
        _, nb = cKDTree(P[anch_idx]).query(P[loose], k=kq)
        nb = anch_idx[np.asarray(nb).reshape(loose.size, kq)]
        lc = self.components[loose]
        pairs = np.unique(np.stack([np.repeat(lc, kq), nb.ravel()], axis=1), axis=0)
        comps, group = np.unique(pairs[:, 0], return_inverse=True)
        self._loose_group_of_vertex = np.searchsorted(comps, lc)
        self._loose_ngroups = comps.size
        self._loose_pair_group = group.ravel()
        self._loose_pair_vertex = pairs[:, 1]

    @staticmethod
    def _index_array(arr, n: int, what: str, width):
        a = np.asarray(arr)
        if a.size == 0:
            shape = (0,) if width is None else (0, width)
            return np.zeros(shape, dtype=np.int64)
        if a.dtype.kind not in "iu":
            raise FitError(f"ARAP: {what} must be integer indices, got dtype {a.dtype}")
        if width is None:
            if a.ndim != 1:
                raise FitError(f"ARAP: {what} must be a 1-D index array, got shape {a.shape}")
        elif a.ndim != 2 or a.shape[1] != width:
            raise FitError(f"ARAP: {what} must be an (m, {width}) index array, got shape {a.shape}")
        bad = (a < 0) | (a >= n)
        if np.any(bad):
            raise FitError(f"ARAP: {what} index {int(a[bad][0])} is outside the {n} vertices")
        return a.astype(np.int64)

    # ------------------------------------------------------------------------------------------
    def _check_q(self, constraint_positions) -> np.ndarray:
        q = np.asarray(constraint_positions, dtype=np.float64)
        k = self.constrained.size
        if q.shape != (k, 2):
            raise FitError(f"ARAP: constraint positions must have shape ({k}, 2), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise FitError("ARAP: constraint positions contain NaN or inf")
        return q

    def _place_loose(self, out: np.ndarray) -> None:
        """Move the loose components (complex positions ``out`` (n,), in place) with their neighbours."""
        if not self._loose.size:
            return
        P = self._Pc
        v = self._loose_pair_vertex
        cp, cq, z = _similarity(P[v], out[v], self._loose_pair_group, self._loose_ngroups)
        g = self._loose_group_of_vertex
        out[self._loose] = cq[g] + z[g] * (P[self._loose] - cp[g])

    def _step1(self, q: np.ndarray) -> np.ndarray:
        """Step 1: every vertex's complex position (n,) (the loose ones not placed yet)."""
        f = self._free
        qz = q[:, 0] + 1j * q[:, 1]
        out = np.zeros(self.n_vertices, dtype=np.complex128)
        out[self.constrained] = qz
        if self.n_free:
            cp, cq, z = _similarity(self._Pc[self.constrained], qz)
            rhs = self._eps1 * (cq[0] + z[0] * (self._Pc[f] - cp[0]))
            rhs -= self._B1 @ qz
            if self._link_rhs1 is not None:
                rhs += self._link_rhs1
            out[f] = self._chol1(rhs)
        return out

    def _step2(self, q: np.ndarray, inter: np.ndarray) -> np.ndarray:
        """Step 2 from step 1's complex positions ``inter`` (n,): the complex positions (n,)."""
        f = self._free
        out = inter.copy()
        if not self.n_free:
            return out
        # sum conj(p_c) q_c == sum conj(p_c) q because the centred rest coordinates sum to 0
        zt = self._Rz @ inter
        az = np.abs(zt)
        tiny = 1e-30 + 1e-24 * (az.max(initial=0.0))
        rot = np.divide(zt, az, out=np.ones_like(zt), where=az > tiny)
        rhs = self._Wz @ rot
        rhs += self._link_rhs2
        rhs -= self._B2 @ (q[:, 0] + 1j * q[:, 1])
        rhs += self._eps2 * inter[f]
        x = self._chol2(rhs.view(np.float64).reshape(-1, 2))
        out[f] = x[:, 0] + 1j * x[:, 1]
        return out

    def _finish(self, out: np.ndarray, what: str) -> np.ndarray:
        """The complex positions ``out`` (n,) with the loose components placed, as (n, 2)."""
        self._place_loose(out)
        xy = np.ascontiguousarray(out).view(np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(xy)):
            raise FitError(f"ARAP {what}: the solution is not finite")
        return xy

    def solve_similarity(self, constraint_positions) -> np.ndarray:
        """Step 1 only (the similarity-transformation result of the paper); arguments, result and
        errors as :meth:`solve`."""
        q = self._check_q(constraint_positions)
        return self._finish(self._step1(q), "step 1")

    def solve(self, constraint_positions) -> np.ndarray:
        """Deformed positions of all vertices (step 1 then step 2 of the paper).

        Parameters
        ----------
        constraint_positions : (k, 2) array_like of float
            Target of each constrained vertex, in the order of ``constrained``.

        Returns
        -------
        positions : (n, 2) ndarray of float
            Constrained vertices exactly at their targets.

        Raises
        ------
        FitError
            Wrong shape or non-finite positions; non-finite solution.
        """
        q = self._check_q(constraint_positions)
        inter = self._step1(q)
        self._place_loose(inter)  # not needed by step 2, but keeps the intermediate complete
        return self._finish(self._step2(q, inter), "step 2")
