"""The last resort of the fold-over repair: a barrier untangler on regions around the folds that are left.

What the local steps of :mod:`charanim_usd.fit.foldover` leave (folds hemmed in by the pinned rim,
mirrored patches wider than a region) goes to :func:`barrier_untangle`: the foldover-free maps method of
Garanzha et al. (2021), an untangling energy with a barrier on each triangle's determinant, minimized by
projected Newton on regions of growing size around each group of folds, with a weak proximity term so
that no vertex shoots out as a spike. Where lifting a group of folds would move a vertex further than a
tenth of the character's height (drawings the template cannot follow, such as a six-armed character), the
group keeps its folds rather than get a spike, and the fit warns.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from charanim_usd.core.geometry import triangle_signed_areas as signed_areas
from charanim_usd.fit.foldover import folds_per_group, grow_region, prepare, vertex_flags

__all__ = ["barrier_untangle", "character_height"]

_THETA = 1.0 / 128.0  # weight of the area term against the shape term (Garanzha et al. 2021)
# Hessian of det(J) with respect to vec(J) = (J00, J01, J10, J11)
_HDET = np.array([[0.0, 0, 0, 1], [0, 0, -1, 0], [0, -1, 0, 0], [1, 0, 0, 0]])


def _chi(d, eps):
    """The regularized determinant (d + sqrt(eps^2 + d^2)) / 2, evaluated without cancellation."""
    s = np.sqrt(eps * eps + d * d)
    return np.where(d >= 0, 0.5 * (d + s), 0.5 * eps * eps / np.maximum(s - d, 1e-300))


def _fatten(P: np.ndarray, quality: float) -> np.ndarray:
    """Reference triangles (t, 3, 2) with the apex of slivers lifted off their longest edge until
    area = ``quality`` * longest edge^2 (an edge-on rim triangle would make the energy needlessly stiff)."""
    P = np.array(P, dtype=np.float64, copy=True)
    L2 = np.stack([np.sum((P[:, (i + 1) % 3] - P[:, i]) ** 2, axis=1) for i in range(3)], axis=1)
    k = np.argmax(L2, axis=1)
    r = np.arange(len(P))
    a, b, c = P[r, k], P[r, (k + 1) % 3], P[r, (k + 2) % 3]
    e = b - a
    L = np.sqrt(np.maximum(L2[r, k], 1e-300))
    nrm = np.stack([-e[:, 1], e[:, 0]], axis=1) / L[:, None]
    ca = c - a
    area = 0.5 * (e[:, 0] * ca[:, 1] - e[:, 1] * ca[:, 0])
    want = quality * L * L
    thin = area < want
    foot = a + (np.sum((c - a) * e, axis=1) / (L * L))[:, None] * e
    lifted = foot + (2.0 * want / L)[:, None] * nrm
    P[r[thin], (k[thin] + 2) % 3] = lifted[thin]
    return P


def character_height(xy: np.ndarray, fixed) -> float:
    """The character's height: the y extent of its ``fixed`` points (the silhouette loop), of every
    point without any."""
    xy = np.asarray(xy)
    fixed = np.asarray(fixed, dtype=np.int64)
    pts = xy[fixed] if len(fixed) else xy
    return float(np.ptp(pts[:, 1])) if len(pts) else 0.0


def _non_degenerate(P: np.ndarray, height: float) -> np.ndarray:
    """Reference triangles (t, 3, 2) whose corners coincide (a zero-area group, coincident template
    points) replaced by a small right triangle, 1e-4 of ``height`` on a side: their edge matrix must
    be invertible."""
    d = (P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1]) - (P[:, 2, 0] - P[:, 0, 0]) * (
        P[:, 1, 1] - P[:, 0, 1]
    )
    side = 1e-4 * max(height, 1e-12)
    bad = ~(np.abs(d) > 1e-12 * side * side)
    if bad.any():
        P = P.copy()
        P[bad] = P[bad, :1] + np.array([[0.0, 0.0], [side, 0.0], [0.0, side]])
    return P


def _eigensystem(j, d, a, c, c1, c2):
    """Eigenvectors (t, 4, 4), as columns, and eigenvalues (t, 4) of the untangling energy's Hessian in J.

    The energy is isotropic, a function of I2 = |J|^2 and I3 = det J, so its Hessian has a closed-form
    eigensystem in the frame of J's signed SVD ``J = U diag(s1, s2) V^T`` (U, V rotations; B. Smith,
    F. de Goes, T. Kim, "Analytic eigensystems for isotropic distortion energies", ACM TOG 2019): the
    twist ``U [[0, -1], [1, 0]] V^T / sqrt 2`` with ``2 f_I2 + f_I3``, the flip ``U [[0, 1], [1, 0]] V^T
    / sqrt 2`` with ``2 f_I2 - f_I3``, and two scalings mixing ``U diag(1, 0) V^T`` and
    ``U diag(0, 1) V^T`` by the 2x2 Hessian of f in (s1, s2). Replaces a batched ``eigh``.
    """
    E, F = 0.5 * (j[:, 0] + j[:, 3]), 0.5 * (j[:, 0] - j[:, 3])
    G, H = 0.5 * (j[:, 2] + j[:, 1]), 0.5 * (j[:, 2] - j[:, 1])
    Q, R = np.hypot(E, H), np.hypot(F, G)
    s1, s2 = Q + R, Q - R
    a1, a2 = np.arctan2(G, F), np.arctan2(H, E)
    phi, theta = 0.5 * (a2 + a1), 0.5 * (a2 - a1)
    u0 = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # U's columns
    u1 = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    v0 = np.stack([np.cos(theta), -np.sin(theta)], axis=-1)  # V^T's rows
    v1 = np.stack([np.sin(theta), np.cos(theta)], axis=-1)

    def outer(p, q):
        return (p[:, :, None] * q[:, None, :]).reshape(-1, 4)

    f2 = (1 - _THETA) / c  # df/dI2
    f23 = -(1 - _THETA) * c1 / c**2  # d2f/dI2 dI3
    da, dda = 2 * _THETA * d, 2 * _THETA
    f3 = (da * c - a * c1) / c**2  # df/dI3
    f33 = dda / c - 2 * da * c1 / c**2 - a * c2 / c**2 + 2 * a * c1**2 / c**3
    # the scaling block: d2f/ds_i ds_j, with dI2/ds = 2 s and dI3/ds = (s2, s1)
    A11 = 2 * f2 + 4 * s1 * s2 * f23 + s2 * s2 * f33
    A22 = 2 * f2 + 4 * s1 * s2 * f23 + s1 * s1 * f33
    A12 = f3 + 2 * (s1 * s1 + s2 * s2) * f23 + s1 * s2 * f33
    mean, half = 0.5 * (A11 + A22), np.hypot(0.5 * (A11 - A22), A12)
    ang = 0.5 * np.arctan2(2 * A12, A11 - A22)
    ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
    D1, D2 = outer(u0, v0), outer(u1, v1)
    r2 = np.sqrt(0.5)
    vecs = np.stack(
        [
            ca * D1 + sa * D2,
            -sa * D1 + ca * D2,
            r2 * (outer(u1, v0) - outer(u0, v1)),
            r2 * (outer(u0, v1) + outer(u1, v0)),
        ],
        axis=-1,
    )
    lam = np.stack([mean + half, mean - half, 2 * f2 + f3, 2 * f2 - f3], axis=-1)
    return vecs, lam


class _Barrier:
    """Garanzha's untangling energy of triangles ``T`` (t, 3) over the ``free`` vertices: value,
    gradient and a PSD-projected sparse Hessian, with one regularization ``eps`` per component."""

    def __init__(
        self,
        ref: np.ndarray,
        xy: np.ndarray,
        T: np.ndarray,
        free: np.ndarray,
        comp: np.ndarray,
        proximity: float = 0.1,
    ):
        self.xy, self.T, self.comp = xy, T, comp
        Dm = np.stack([ref[:, 1] - ref[:, 0], ref[:, 2] - ref[:, 0]], axis=-1)  # edges as columns
        Dinv = np.linalg.inv(Dm)
        t = len(T)
        # vec(J) = B q, q = the triangle's corners (x0, y0, x1, y1, x2, y2), J = Ds Dm^-1
        B = np.zeros((t, 4, 6))
        for i in range(2):
            for j in range(2):
                for k in range(2):
                    B[:, 2 * i + j, 2 * (k + 1) + i] += Dinv[:, k, j]
                    B[:, 2 * i + j, i] -= Dinv[:, k, j]
        self.B, self.Bt = B, np.ascontiguousarray(B.transpose(0, 2, 1))
        self.Dinv_cols = np.ascontiguousarray(Dinv.reshape(t, 4).T)  # Dinv00, Dinv01, Dinv10, Dinv11
        self.w = 1.0 / np.bincount(comp)[comp]  # every component weighs the same
        local = np.full(len(xy), -1, dtype=np.int64)
        local[free] = np.arange(len(free))
        self.free = free
        loc = local[T]
        dof = np.stack([2 * loc, 2 * loc + 1], axis=-1).reshape(t, 6)
        dof[np.repeat(loc < 0, 2, axis=1)] = -1
        self.dof = dof
        self.has = dof >= 0
        ok = (dof[:, :, None] >= 0) & (dof[:, None, :] >= 0)
        self.ok, self.rows = ok, np.broadcast_to(dof[:, :, None], (t, 6, 6))[ok]
        self.cols = np.broadcast_to(dof[:, None, :], (t, 6, 6))[ok]
        # the Hessian's CSC pattern, once: entry k of the triangles' blocks (then the diagonal) adds
        # into data[slot[k]], so each assembly is one bincount instead of a COO sort
        nf = 2 * len(free)
        rows = np.concatenate([self.rows, np.arange(nf)])
        cols = np.concatenate([self.cols, np.arange(nf)])
        keys, self.slot = np.unique(cols * nf + rows, return_inverse=True)
        self.indices = (keys % nf).astype(np.int32)
        self.indptr = np.searchsorted(keys // nf, np.arange(nf + 1)).astype(np.int32)
        # its upper triangle's pattern, which the LDL^T factorization takes as it is (given the whole
        # matrix, QDLDL cuts the triangle out at every Newton step)
        self.up = np.flatnonzero(keys % nf <= keys // nf)
        self.indices_up = self.indices[self.up]
        self.indptr_up = np.searchsorted(keys[self.up] // nf, np.arange(nf + 1)).astype(np.int32)
        # a proximity term keeps free vertices near where they start: without it a vertex that only
        # a few front-facing triangles hold can shoot far out (a spike) to lift a fold elsewhere;
        # moving every vertex of a group by one mean edge length costs ``proximity``
        vcomp = np.zeros(len(free), dtype=np.int64)
        vcomp[loc[loc >= 0]] = np.repeat(comp, 3).reshape(-1, 3)[loc >= 0]
        edge2 = np.mean(np.sum((xy[T] - xy[np.roll(T, 1, axis=1)]) ** 2, axis=2))
        self.vcomp = vcomp
        self.vcomp2 = np.repeat(vcomp, 2)
        self.x0 = xy[free].ravel().copy()
        self.wv = np.repeat(proximity / (np.bincount(vcomp)[vcomp] * max(edge2, 1e-300)), 2)
        self.entry_tri = np.repeat(np.arange(t), ok.sum(axis=(1, 2)))  # triangle of each Hessian entry
        self._whole = _Part(self, None)
        self._parts: dict = {}

    def part(self, comps: np.ndarray | None) -> _Part:
        """The arrays of the components ``comps`` ((ncomp,) bool; None: all), kept for the last few masks."""
        if comps is None or comps.all():
            return self._whole
        key = np.packbits(comps).tobytes()
        if key not in self._parts:
            if len(self._parts) >= 4:  # the active components' and a few line searches'
                self._parts.pop(next(iter(self._parts)))
            self._parts[key] = _Part(self, comps)
        return self._parts[key]

    def jacobians(self, x, part: _Part | None = None):
        """vec(J) (t, 4) = (J00, J01, J10, J11) of every triangle (of ``part``'s: (s, 4)):
        J = Ds Dm^-1, elementwise."""
        part = self._whole if part is None else part
        q = self.xy.copy()
        q[self.free] = x.reshape(-1, 2)
        P = q[part.T]
        D = part.Dinv_cols
        e1, e2 = (P[:, 1] - P[:, 0]).T, (P[:, 2] - P[:, 0]).T  # Ds's columns, as rows
        return np.stack(
            [
                e1[0] * D[0] + e2[0] * D[2],
                e1[0] * D[1] + e2[0] * D[3],
                e1[1] * D[0] + e2[1] * D[2],
                e1[1] * D[1] + e2[1] * D[3],
            ],
            axis=1,
        )

    def dets(self, x):
        j = self.jacobians(x)
        return j[:, 0] * j[:, 3] - j[:, 1] * j[:, 2]

    def energy(self, x, eps_t, ncomp, derivatives=False, project=True, comps=None):
        """The energy per component (ncomp,) at the free dofs ``x`` (2 f,) with the per-triangle
        ``eps_t`` (t,); with ``derivatives`` also the gradient (2 f,) and the Hessian (2 f, 2 f) (its
        PSD projection with ``project``). ``comps`` ((ncomp,) bool) evaluates only those components:
        the others' energies are 0 and their gradient and Hessian entries are left out (each
        component's terms are its own, so what is evaluated is exactly what the whole call gives)."""
        part = self.part(comps)
        dofs, w = part.dofs, part.w
        j = self.jacobians(x, part)
        eps_t = eps_t[part.tri]
        d = j[:, 0] * j[:, 3] - j[:, 1] * j[:, 2]
        c = _chi(d, eps_t)
        a = (1 - _THETA) * np.einsum("tr,tr->t", j, j) + _THETA * (d * d + 1)
        f = a / c
        dx = (x - self.x0)[dofs]
        wv = self.wv[dofs]
        per = np.bincount(part.comp, w * f, minlength=ncomp) + np.bincount(
            part.vcomp2, wv * dx * dx, minlength=ncomp
        )
        if not derivatives:
            return per
        s = np.sqrt(eps_t * eps_t + d * d)
        c1, c2 = c / s, 0.5 * eps_t * eps_t / s**3  # chi' and chi''
        gd = np.stack([j[:, 3], -j[:, 2], -j[:, 1], j[:, 0]], axis=-1)
        ga = 2 * (1 - _THETA) * j + 2 * _THETA * d[:, None] * gd
        gf = ga / c[:, None] - (a * c1 / c**2)[:, None] * gd
        if project:  # each 4x4 onto the PSD cone (the energy is polyconvex, not convex, in J)
            vecs, lam = _eigensystem(j, d, a, c, c1, c2)
            lam = np.maximum(lam, 1e-9 * np.abs(lam).max(axis=1, keepdims=True))
            # B^T (V diag(lam) V^T) B = W diag(lam) W^T with W = B^T V, the eigenvectors in corner space
            W = part.Bt @ vecs  # (t, 6, 4)
            Hq = (W * (lam * w[:, None])[:, None, :]) @ W.transpose(0, 2, 1)
        else:  # the exact Hessian in J
            dd = gd[:, :, None] * gd[:, None, :]
            ad = ga[:, :, None] * gd[:, None, :]
            Hf = (
                (2 * (1 - _THETA) * np.eye(4) + 2 * _THETA * (dd + d[:, None, None] * _HDET))
                / c[:, None, None]
                - (c1 / c**2)[:, None, None] * (ad + ad.transpose(0, 2, 1))
                - (a / c**2)[:, None, None] * (c2[:, None, None] * dd + c1[:, None, None] * _HDET)
                + (2 * a * c1**2 / c**3)[:, None, None] * dd
            )
            Hq = (part.Bt @ Hf @ part.B) * w[:, None, None]
        gq = np.einsum("tqk,tk->tq", part.Bt, gf) * w[:, None]
        nf = 2 * len(self.free)
        g = np.bincount(part.dof_has, gq[part.has], minlength=nf)
        g[dofs] += 2.0 * wv * dx
        data = np.bincount(part.slot, np.concatenate([Hq[part.ok], 2.0 * wv]), minlength=len(self.indices))
        H = sp.csc_matrix((data, self.indices, self.indptr), shape=(nf, nf))
        return per, g, H

    def upper(self, H: sp.csc_matrix, act: np.ndarray | None = None) -> sp.csc_matrix:
        """The upper triangle of a Hessian :meth:`energy` assembled (its entries in the pattern's order),
        restricted to the rows and columns ``act`` (sorted dofs; all by default).

        The restriction's pattern is kept for the last ``act`` (it changes only when a component is
        solved), so a Newton step takes one gather of the values instead of sparse fancy indexing."""
        nf = H.shape[0]
        if act is None or len(act) == nf:
            return sp.csc_matrix((H.data[self.up], self.indices_up, self.indptr_up), shape=H.shape)
        kept = getattr(self, "_kept_act", None)
        if kept is None or not np.array_equal(kept[0], act):
            loc = np.full(nf, -1, dtype=np.int64)
            loc[act] = np.arange(len(act))
            col = np.repeat(np.arange(nf), np.diff(self.indptr_up))
            take = np.flatnonzero((loc[self.indices_up] >= 0) & (loc[col] >= 0))
            indptr = np.zeros(len(act) + 1, dtype=np.int64)
            np.add.at(indptr, loc[col[take]] + 1, 1)
            kept = (act.copy(), self.up[take], loc[self.indices_up[take]].astype(np.int32), np.cumsum(indptr))
            self._kept_act = kept
        _, slots, indices, indptr = kept
        return sp.csc_matrix((H.data[slots], indices, indptr), shape=(len(act), len(act)))


class _Part:
    """The arrays of :class:`_Barrier` restricted to the triangles and dofs of some components
    (``comps`` (ncomp,) bool, None: all of them), in their order: what :meth:`_Barrier.energy`
    evaluates when only those components are still being solved."""

    def __init__(self, bar: _Barrier, comps: np.ndarray | None):
        if comps is None:
            tri = entries = dofs = slice(None)
        else:
            tri = np.flatnonzero(comps[bar.comp])
            entries = np.flatnonzero(comps[bar.comp[bar.entry_tri]])
            dofs = np.flatnonzero(comps[bar.vcomp2])
        self.tri, self.dofs = tri, dofs
        self.T, self.Dinv_cols = bar.T[tri], bar.Dinv_cols[:, tri]
        self.comp, self.w, self.vcomp2 = bar.comp[tri], bar.w[tri], bar.vcomp2[dofs]
        self.B, self.Bt, self.ok, self.has = bar.B[tri], bar.Bt[tri], bar.ok[tri], bar.has[tri]
        self.dof_has = bar.dof[tri][self.has]
        # the Hessian's entries then its diagonal, as :class:`_Barrier`'s pattern orders them
        diag = bar.slot[len(bar.rows) :]
        self.slot = bar.slot if comps is None else np.concatenate([bar.slot[entries], diag[dofs]])


def _barrier_solve(bar: _Barrier, x, ncomp, stages, newton, margin, budget, patience=8):
    """Minimize the barrier energy with a decreasing eps per component (Garanzha et al. 2021, section 3),
    by projected Newton with a backtracking line search per component. ``budget`` is a one-element list
    of the triangle-steps (triangles times Newton steps) left, spent here. Returns (x, solved (ncomp,)).

    The Newton systems are symmetric positive definite (PSD-projected Hessians plus the proximity
    term's diagonal), so they are solved by a sparse LDL^T factorization (QDLDL, with AMD ordering),
    whose symbolic part is kept while the active dofs stay the same: each further step only refactors
    the values, which costs a fraction of a fresh factorization."""
    import qdldl

    comp_t = bar.comp
    solver, solver_act = None, None
    comp_dof = np.zeros(2 * len(bar.free), dtype=np.int64)
    comp_dof[bar.dof[bar.has]] = np.repeat(comp_t, 6).reshape(-1, 6)[bar.has]

    def dmin(x):
        return np.minimum.reduceat(*_grouped(bar.dets(x), comp_t, ncomp))

    dm = dmin(x)
    eps = np.sqrt(1e-12 + 0.04 * np.minimum(dm, 0.0) ** 2)
    solved = dm > margin
    active = ~solved
    best, since = dm.copy(), np.zeros(ncomp, dtype=np.int64)
    for _ in range(stages):
        if not active.any():
            break
        # only the active components are evaluated (the others' energies are 0, their dofs held)
        E0 = bar.energy(x, eps[comp_t], ncomp, comps=active)
        for _ in range(newton):
            if budget[0] <= 0:
                break
            budget[0] -= len(bar.T)
            E, g, H = bar.energy(x, eps[comp_t], ncomp, derivatives=True, comps=active)
            act = np.flatnonzero(active[comp_dof])
            Ha = bar.upper(H, act)  # (a principal submatrix of an upper triangle is upper triangular)
            diag = Ha.diagonal()  # every diagonal entry is stored (the proximity term)
            Ha.setdiag(diag + 1e-12 * np.abs(diag).max())
            if solver is not None and np.array_equal(act, solver_act):
                solver.update(Ha, upper=True)
            else:
                solver, solver_act = qdldl.Solver(Ha, upper=True), act
            dx = np.zeros_like(x)
            dx[act] = -solver.solve(g[act])
            slope = np.bincount(comp_dof, g * dx, minlength=ncomp)
            step = np.where(active, 1.0, 0.0)
            trying = active
            En = np.zeros(ncomp)
            for _ in range(40):  # each try evaluates the components whose step was halved
                En = np.where(
                    trying, bar.energy(x + step[comp_dof] * dx, eps[comp_t], ncomp, comps=trying), En
                )
                good = np.isfinite(En) & (En <= E + 1e-4 * step * slope)
                retry = active & ~good & (step > 1e-10)
                if not retry.any():
                    break
                step = np.where(retry, 0.5 * step, step)
                trying = retry
            step = np.where(np.isfinite(En) & (En <= E + 1e-4 * step * slope), step, 0.0)
            x = x + step[comp_dof] * dx
            if np.all(np.abs(E - En)[active] <= 1e-9 * np.abs(E[active])):
                break
        E1 = bar.energy(x, eps[comp_t], ncomp, comps=active)
        dm = dmin(x)
        sigma = np.maximum(1.0 - np.divide(E1, E0, out=np.ones(ncomp), where=active), 0.6)
        mu = (1.0 - sigma) * _chi(dm, eps)
        eps = np.where(dm < mu, 2.0 * np.sqrt(np.maximum(mu * (mu - dm), 0.0)), 1e-10)
        solved |= active & (dm > margin)
        improved = dm > best + 1e-3 * np.abs(best)
        best = np.maximum(best, dm)
        since = np.where(improved, 0, since + 1)
        active &= ~solved & (since < patience) & (budget[0] > 0)
    return x, solved


def _grouped(values, groups, ngroups):
    """``values`` sorted by group and the reduceat offsets (every group non-empty)."""
    order = np.argsort(groups, kind="stable")
    starts = np.searchsorted(groups[order], np.arange(ngroups))
    return values[order], starts


def barrier_untangle(
    rest_xy,
    xy,
    faces,
    fixed,
    rings=(4, 12, 36, 1, 3, 9, 27),
    rel: float = 1e-6,
    quality: float = 0.05,
    margin: float = 1e-3,
    stages: int = 20,
    newton: int = 4,
    max_move: float = 0.1,
    work: int = 1_500_000,
    height: float | None = None,
):
    """Lift the folds that are left by a global barrier method on the regions around them.

    Follows V. Garanzha, I. Kaporin, L. Kudryavtseva, F. Protais, N. Ray, D. Sokolov, "Foldover-free
    maps in 50 lines of code" (ACM TOG 40(4), SIGGRAPH 2021): the free vertices of a region minimize
    ``sum_t (1 - theta) |J_t|^2 / chi(det J_t, eps) + theta (det J_t^2 + 1) / chi(det J_t, eps)``,
    ``J_t`` the Jacobian from the rest triangle (scaled to the region's current area; slivers
    fattened to ``quality``) to the deformed one, ``chi`` a regularized determinant whose ``eps`` is
    lowered between minimizations as in the paper until every determinant is positive; each
    minimization is a projected Newton method (per-triangle Hessians projected on the PSD cone, one
    sparse factorization per step). Unlike the local untangler, whole patches move together, so it
    lifts what :func:`~charanim_usd.fit.foldover.untangle` and
    :func:`~charanim_usd.fit.foldover.reembed` leave stuck (folds hemmed in by the pinned rim).

    A region is the front-facing triangles within ``rings`` rings of a connected group of folds; its
    border and ``fixed`` are held. Each group is solved on its own (its own ``eps``) and kept only if it
    ends with fewer folded triangles; groups that are not solved are tried again with the next, larger
    ``rings``. A group whose result moves a vertex further than ``max_move`` times the height of the
    ``fixed`` vertices (the character) is not kept either: on drawings the template cannot follow (six
    arms), lifting every fold can cost a spike, which an artist sees more than a fold.

    Parameters
    ----------
    rest_xy, xy : ndarray, shape (n, 2)
        Projected rest and deformed points; ``xy`` is not modified.
    faces : ndarray of int, shape (m, 3)
    fixed : ndarray of int, shape (k,)
        Vertices that must not move (the constrained silhouette).
    rings : sequence of int
        Region sizes tried in turn.
    rel : float
        Front-facing threshold, as in :func:`charanim_usd.fit.foldover.folded`.
    quality, margin : float
        Sliver threshold of the reference triangles; smallest determinant of a solved region.
    stages, newton : int
        Bounds on eps decreases and on Newton steps per decrease.
    max_move : float
        Largest move of a vertex in a kept group, relative to the height of ``fixed``.
    work : int
        Bound on the whole call's effort, in triangle-steps (triangles of a region times Newton steps;
        deterministic, unlike a time limit).
    height : float, optional
        The character's height ``max_move`` is relative to; by default the height of ``fixed`` (give
        it when ``xy`` is a part of the character, :func:`charanim_usd.fit.repair.on_region`).

    Returns
    -------
    xy : ndarray, shape (n, 2)
        ``xy[fixed]`` unchanged; only vertices of accepted regions moved.
    remaining : int
        Front-facing triangles still turned over.
    moved : int
        Vertices that were moved.
    """
    rest_xy, xy, faces, front, _ = prepare(rest_xy, xy, faces, rel)
    n = len(xy)
    F = faces[front]
    if not len(F):
        return xy, 0, 0
    is_fixed = vertex_flags(n, fixed)
    if height is None:
        height = character_height(xy, fixed)
    moved = np.zeros(n, dtype=bool)
    budget = [int(work)]
    for r in rings:
        bad = signed_areas(xy, F) < 0
        if not bad.any() or budget[0] <= 0:
            break
        region, held = grow_region(F, bad, n, r)
        held |= is_fixed
        T = F[region & np.any(~held[F], axis=1)]
        if not len(T):
            continue
        free, free_group, group, ngroups = _groups(T, held, n)
        # reference: rest triangles scaled per group to the group's current area
        area_now = np.bincount(group, np.abs(signed_areas(xy, T)), minlength=ngroups)
        area_rest = np.bincount(group, signed_areas(rest_xy, T), minlength=ngroups)
        ok = (area_now > 0) & (area_rest > 0)
        scale = np.sqrt(np.where(ok, area_now, 1.0) / np.where(ok, area_rest, 1.0))[group]
        ref = _non_degenerate(_fatten(rest_xy[T] * scale[:, None, None], quality), height)
        bar = _Barrier(ref, xy, T, free, group)
        x, _ = _barrier_solve(bar, xy[free].ravel(), ngroups, stages, newton, margin, budget)
        new = xy.copy()
        new[free] = x.reshape(-1, 2)
        take = _kept(xy, new, T, group, free, free_group, max_move * height)
        moved[take[np.any(new[take] != xy[take], axis=1)]] = True
        xy[take] = new[take]
    remaining = int(np.count_nonzero(signed_areas(xy, F) < 0))
    return xy, remaining, int(np.count_nonzero(moved))


def _groups(T: np.ndarray, held: np.ndarray, n: int):
    """The groups of a region's triangles ``T`` (t, 3): free vertices joined by a triangle (held
    vertices do not couple them). Returns the free vertices (f,), the group of each (f,), the group of
    each triangle (t,) and the number of groups."""
    from scipy.sparse.csgraph import connected_components

    loose = ~held[T]
    rows = np.repeat(T[:, :, None], 3, axis=2)[loose[:, :, None] & loose[:, None, :]]
    cols = np.repeat(T[:, None, :], 3, axis=1)[loose[:, :, None] & loose[:, None, :]]
    A = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, label = connected_components(A, directed=False)
    first_free = T[np.arange(len(T)), np.argmax(loose, axis=1)]
    used, group = np.unique(label[first_free], return_inverse=True)
    free = np.flatnonzero(~held & np.isin(label, used) & (np.bincount(T.ravel(), minlength=n) > 0))
    return free, np.searchsorted(used, label[free]), group, len(used)


def _kept(xy, new, T, group, free, free_group, max_travel) -> np.ndarray:
    """The free vertices whose group's result is kept: it folds less (its triangles are the only ones
    that changed) and no vertex of it went further than ``max_travel`` (a spike is worse than a fold)."""
    ngroups = int(group.max()) + 1
    before = folds_per_group(xy, T, group, ngroups)
    after = folds_per_group(new, T, group, ngroups)
    travel = np.zeros(ngroups)
    np.maximum.at(travel, free_group, np.linalg.norm(new[free] - xy[free], axis=1))
    keep = (after < before) & (travel <= max_travel)
    return free[keep[free_group]]
