"""The exact row-space form for ``reg_g`` in {"l2", "projection"}: ``g = V β``.

The optimal ``g`` lies in the row space of ``M = [Up; Yp; Uf; Yf]`` (any component in
``null(M)`` only adds to the regularizer), so ``g = V β`` with ``V`` an orthonormal basis of
that row space solves the same problem with ``rank(M) <= (m+p)L`` variables instead of
``Nc``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..general import recover_primal, write_primal
from ..problem import ProblemSpec, QPData, qp_data, row_space, row_space_basis, sym_params
from .base import QPForm

__all__ = ["ReducedPrimal"]

INF = np.inf


class ReducedPrimal(QPForm):
    """Exact subspace form for ``reg_g`` in {"l2", "projection"}: ``g = V β``.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.
    """

    kind = "reduced"
    label = "row-space reduction"
    reg_g = ("l2", "projection")
    description = (
        "Reduced primal: g = V β with V an orthonormal basis of the row space of the stacked "
        "Hankel matrix [Up; Yp; Uf; Yf] — exact, since a component of g in its null space "
        "only adds to the regularizer. The plans are Uf V β and Yf V β."
    )

    @classmethod
    def supports(cls, spec: ProblemSpec) -> bool:
        """Its ``reg_g`` with any general term except user terms that read ``g`` itself
        (their null-space part of ``g`` is not only a cost).

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        bool
        """
        return spec.reg_g in cls.reg_g and (spec.extra is None or not spec.extra.reads_g)

    def build(self, spec: ProblemSpec) -> QPData:
        """Write the problem in this form and extract its QP data.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        QPData
        """
        M, space, MV, W = _reduction(spec)
        self._space = space
        r = space.rank
        if not spec.is_basic():
            return self._build_general(spec, M, space.V, MV, W)
        Ti, N, pp = spec.T_ini, spec.N, spec.p
        UpV, YpV, UfV, YfV = _blocks(spec, MV)
        Qb = np.kron(np.eye(N), spec.Q)
        Rb = np.kron(np.eye(N), spec.R)

        p, par = sym_params(spec)
        beta = ca.MX.sym("beta", r)
        ns = pp * Ti
        if spec.reg_y == "l1":
            sp_, sm_ = ca.MX.sym("s_plus", ns), ca.MX.sym("s_minus", ns)
            z = ca.vertcat(beta, sp_, sm_)
            sigma = sp_ - sm_
            reg_y = ca.sum1(sp_ + sm_)
            z_slices = {
                "beta": slice(0, r),
                "s_plus": slice(r, r + ns),
                "s_minus": slice(r + ns, r + 2 * ns),
            }
        else:
            sig = ca.MX.sym("sigma", ns)
            z = ca.vertcat(beta, sig)
            sigma = sig
            reg_y = ca.dot(sig, sig)
            z_slices = {"beta": slice(0, r), "sigma": slice(r, r + ns)}
        # ‖Vβ‖² = ‖β‖²: keep the l2 term diagonal so only P's diagonal depends on λ_g
        reg_g = ca.dot(beta, beta) if W is None else ca.bilin(ca.DM(W), beta, beta)
        ey = ca.mtimes(ca.DM(YfV), beta) - par["y_ref"]
        eu = ca.mtimes(ca.DM(UfV), beta) - par["u_ref"]
        f = (
            ca.bilin(ca.DM(Qb), ey, ey)
            + ca.bilin(ca.DM(Rb), eu, eu)
            + par["lambda_g"] * reg_g
            + par["lambda_y"] * reg_y
        )
        eq = ca.vertcat(
            ca.mtimes(ca.DM(UpV), beta) - par["u_ini"],
            ca.mtimes(ca.DM(YpV), beta) - sigma - par["y_ini"],
        )
        rows, lo, hi = [], [], []
        u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
        for mat, blo, bhi in ((UfV, u_lo, u_hi), (YfV, y_lo, y_hi)):
            keep = np.isfinite(blo) | np.isfinite(bhi)
            if keep.any():
                rows.append(ca.mtimes(ca.DM(mat[keep]), beta))
                lo.append(blo[keep])
                hi.append(bhi[keep])
        if spec.reg_y == "l1":
            rows.append(ca.vertcat(sp_, sm_))
            lo.append(np.zeros(2 * ns))
            hi.append(np.full(2 * ns, INF))
        ineq = ca.vertcat(*rows) if rows else ca.MX(0, 1)
        lo_v = ca.DM(np.concatenate(lo)) if lo else ca.DM(0, 1)
        hi_v = ca.DM(np.concatenate(hi)) if hi else ca.DM(0, 1)
        self.z_slices = z_slices
        self.extra = _Extra(rank=r, row_space=space)
        return qp_data(spec, z, p, f, eq, ineq, lo_v, hi_v)

    def _build_general(self, spec: ProblemSpec, M, V, MV, W) -> QPData:
        """The general problem's terms (:func:`deepc_casadi.general.write_primal`), ``g = Vβ``."""
        p, par = sym_params(spec)
        beta = ca.MX.sym("beta", V.shape[1])
        reg = ca.dot(beta, beta) if W is None else ca.bilin(ca.DM(W), beta, beta)
        data, zs = write_primal(spec, p, par, beta, V, par["lambda_g"] * reg, False)
        zs["beta"] = zs["core"]
        self.z_slices = zs
        self.extra = _Extra(V=V, rank=V.shape[1], G=V, MG=MV, row_space=self._space)
        return data

    def __init__(self, spec: ProblemSpec) -> None:
        super().__init__(spec)
        # M g = (M V) β: an (m+p)L x r product instead of (m+p)L x Nc
        self._MV = self._space.XV
        zs = self.z_slices
        self._beta = zs["beta"]
        self._sigma = zs.get("sigma")
        self._s_pm = (zs["s_plus"], zs["s_minus"]) if "s_plus" in zs else None

    def recover(self, x, w, params, sl):
        """``(M g, g, σ)`` with ``g = V β``.

        Parameters
        ----------
        x, w : ndarray
            Primal solution and row multipliers.
        params : ndarray
            The parameter vector.
        sl : dict
            Its slices.

        Returns
        -------
        Mg, g, sigma : ndarray
        """
        if "core" in self.z_slices:
            return recover_primal(self, x, params, sl)
        beta = x[self._beta]
        g = self._space.combine(beta)
        Mg = self._MV @ beta
        if self._sigma is not None:
            sigma = x[self._sigma]
        else:
            sigma = x[self._s_pm[0]] - x[self._s_pm[1]]
        return Mg, g, sigma

    def g_sensitivity(self, dx, dw):
        """``∂g = V ∂β``.

        Parameters
        ----------
        dx, dw : ndarray
            Derivatives of ``z`` and of the row multipliers.

        Returns
        -------
        ndarray
        """
        return self._space.combine(dx[self._beta])

    def plan_matrix(self):
        """``u_plan = [Uf V, 0] z``.

        Returns
        -------
        M : ndarray
            ``[Uf V, 0]``.
        reads : str
            ``"z"``.
        """
        M = np.zeros((self.spec.Uf.shape[0], self.n))
        k = self.spec.Up.shape[0] + self.spec.Yp.shape[0]
        M[:, self._beta] = self._MV[k : k + self.spec.Uf.shape[0]]
        return M, "z"

    def g_symbolic(self, x, lam_rows):
        """``g = V β``.

        Parameters
        ----------
        x, lam_rows : casadi.MX
            Conic solution and row multipliers.

        Returns
        -------
        casadi.MX
        """
        return ca.mtimes(ca.DM(self.extra["V"]), x[self._beta])

    # -- the C export

    export_template = "reduced"

    def export_fields(self) -> dict[str, object]:
        """The regularizer and the rank of ``V`` (stated in the export's README).

        Returns
        -------
        dict of str to object
        """
        return {"reg_g": self.spec.reg_g, "rank": self.extra["rank"]}

    def export_macros(self) -> dict[str, int]:
        """``FORM_REDUCED = 1``: the plan is read from ``β``.

        Returns
        -------
        dict of str to int
        """
        return {"FORM_REDUCED": 1}

    # -- new data (DeePC.update_data)

    def refresh(self, spec: ProblemSpec) -> QPForm:
        """This form on new data (:meth:`QPForm.refresh`): the basis ``V`` (its rank may
        change) and the QP's numbers recomputed with NumPy, the data as ``d0 + J p``
        (:attr:`~QPForm.affine_data`); a general problem: the symbolic build.

        Parameters
        ----------
        spec : ProblemSpec
            The problem on the new data.

        Returns
        -------
        QPForm
        """
        if not spec.is_basic():
            return super().refresh(spec)
        M, space, MV, W = _reduction(spec)
        r, Ti, N, m, pp = space.rank, spec.T_ini, spec.N, spec.m, spec.p
        ns = pp * Ti
        if spec.reg_y == "l1":
            zs = {
                "beta": slice(0, r),
                "s_plus": slice(r, r + ns),
                "s_minus": slice(r + ns, r + 2 * ns),
            }
        else:
            zs = {"beta": slice(0, r), "sigma": slice(r, r + ns)}
        n, b_ = max(z.stop for z in zs.values()), zs["beta"]
        UpV, YpV, UfV, YfV = _blocks(spec, MV)
        Qb, Rb = np.kron(np.eye(N), spec.Q), np.kron(np.eye(N), spec.R)
        W = np.eye(r) if W is None else W
        # P = P0 + λ_g Pg + λ_y Py (the Hessian of the cost, no factor ½)
        P0, Pg, Py = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
        P0[b_, b_] = 2.0 * (YfV.T @ Qb @ YfV + UfV.T @ Rb @ UfV)
        Pg[b_, b_] = 2.0 * W
        if spec.reg_y == "l2":
            Py[zs["sigma"], zs["sigma"]] = 2.0 * np.eye(ns)
        dense = np.zeros((n, n), bool)
        dense[b_, b_] = True  # the β block is dense in the built form too
        P, rows, cols = _csc(P0, dense | (Pg != 0) | (Py != 0))
        var = np.flatnonzero((Pg[rows, cols] != 0) | (Py[rows, cols] != 0))
        A, C, lo, hi = self._rows(spec, zs, n, UpV, YpV, UfV, YfV)
        sizes = (("P", var.size), ("q", n), ("b", A.shape[0]), ("l", lo.size), ("u", hi.size))
        so, k = {}, 0
        for nm, size in sizes:
            so[nm] = slice(k, k + size)
            k += size
        # the data vector [P.data[P_var]; q; b; l; u] = d0 + J p
        sl = spec.param_slices()
        d0, J = np.zeros(k), np.zeros((k, spec.n_params))
        kq, kb = so["q"].start, so["b"].start
        d0[so["P"]] = P0[rows[var], cols[var]]
        J[so["P"], sl["lambda_g"].start] = Pg[rows[var], cols[var]]
        J[so["P"], sl["lambda_y"].start] = Py[rows[var], cols[var]]
        qb = slice(kq + b_.start, kq + b_.stop)
        J[qb, sl["y_ref"]] = -2.0 * YfV.T @ Qb
        J[qb, sl["u_ref"]] = -2.0 * UfV.T @ Rb
        if spec.reg_y == "l1":
            J[kq + zs["s_plus"].start : kq + zs["s_minus"].stop, sl["lambda_y"].start] = 1.0
        J[kb : kb + m * Ti, sl["u_ini"]] = np.eye(m * Ti)
        J[kb + m * Ti : kb + m * Ti + ns, sl["y_ini"]] = np.eye(ns)
        d0[so["l"]], d0[so["u"]] = lo, hi
        new = self._with_numbers(spec, P, A, C, None, M=M)
        new.extra = _Extra(rank=r, row_space=space)
        new.n, new.z_slices, new.P_var, new.out_slices = n, zs, var, so
        new.affine_data = (d0, J)
        new._space, new._MV = space, MV
        new._beta, new._sigma = zs["beta"], zs.get("sigma")
        new._s_pm = (zs["s_plus"], zs["s_minus"]) if "s_plus" in zs else None
        return new

    def warm_map(self, old: QPForm):
        """The old ``β`` through ``g = V_old β`` projected on the new basis,
        ``β = V_newᵀ V_old β_old``; the slacks as they are (None: other sizes).

        Parameters
        ----------
        old : QPForm
            The form on the previous data.

        Returns
        -------
        callable or None
        """
        if super().warm_map(old) is None or old.z_slices != self.z_slices:
            return None
        b_, new, before = self.z_slices["beta"], self._space, getattr(old, "_space", None)
        if before is None:
            return None

        def move(z: np.ndarray) -> np.ndarray:
            z = np.array(z, float)
            z[b_] = new.coordinates(before.combine(z[b_]))
            return z

        return move

    @staticmethod
    def _rows(spec: ProblemSpec, zs: dict, n: int, UpV, YpV, UfV, YfV):
        """``A`` (``Up V β = u_ini``, ``Yp V β - σ = y_ini``), ``C`` (finite bounds, the ℓ1
        slack's signs) and the rows' bounds of the basic problem."""
        Ti, m, ns, b_ = spec.T_ini, spec.m, spec.p * spec.T_ini, zs["beta"]
        A = np.zeros((m * Ti + ns, n))
        A[: m * Ti, b_], A[m * Ti :, b_] = UpV, YpV
        if spec.reg_y == "l1":
            A[m * Ti :, zs["s_plus"]], A[m * Ti :, zs["s_minus"]] = -np.eye(ns), np.eye(ns)
        else:
            A[m * Ti :, zs["sigma"]] = -np.eye(ns)
        crow, lo, hi = [np.zeros((0, n))], [np.zeros(0)], [np.zeros(0)]
        u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
        for mat, blo, bhi in ((UfV, u_lo, u_hi), (YfV, y_lo, y_hi)):
            keep = np.isfinite(blo) | np.isfinite(bhi)
            row = np.zeros((int(keep.sum()), n))
            row[:, b_] = mat[keep]
            crow.append(row)
            lo.append(blo[keep])
            hi.append(bhi[keep])
        if spec.reg_y == "l1":
            crow.append(np.eye(2 * ns, n, zs["s_plus"].start))
            lo.append(np.zeros(2 * ns))
            hi.append(np.full(2 * ns, INF))
        C = np.vstack(crow)
        mask_a, mask_c = A != 0, C != 0
        mask_a[:, b_] = True  # the data blocks are dense in the built form too
        mask_c[: C.shape[0] - (2 * ns if spec.reg_y == "l1" else 0), b_] = True
        return _csc(A, mask_a)[0], _csc(C, mask_c)[0], np.concatenate(lo), np.concatenate(hi)


def _reduction(spec: ProblemSpec):
    """``M = [Up; Yp; Uf; Yf]``, the basis ``V`` of its row space, ``M V`` and the
    projection regularizer's weight ``W`` on ``β`` (None for ``"l2"``: the identity).

    ``W = I - Vφ Vφᵀ`` with ``Vφ`` a basis of the row space of ``B = [Up; Yp; Uf] V``, the
    first rows of ``M V``: the rows of ``[Up; Yp; Uf]`` lie in the row space of ``M``, so
    ``B`` has their singular values and ``V Vφ`` spans their row space (the regularizer's
    projector in ``β``), without a second factorization of an ``· x Nc`` matrix.
    """
    M = np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf])
    space = row_space(M, spec.rank_rtol)
    MV = space.XV
    if spec.reg_g != "projection":
        return M, space, MV, None
    k = spec.Up.shape[0] + spec.Yp.shape[0] + spec.Uf.shape[0]
    Vphi = row_space_basis(MV[:k], spec.rank_rtol)
    W = np.eye(space.rank) - Vphi @ Vphi.T
    return M, space, MV, 0.5 * (W + W.T)


class _Extra(dict):
    """The form's :attr:`~QPForm.extra`; its ``"V"`` formed from the row space
    (:class:`~deepc_casadi.problem.RowSpace`) on first use."""

    def __missing__(self, key):
        if key == "V" and "row_space" in self:
            V = self["V"] = self["row_space"].V
            return V
        raise KeyError(key)


def _blocks(spec: ProblemSpec, MV: np.ndarray):
    """``Up V, Yp V, Uf V, Yf V``: the row blocks of ``M V``."""
    k1 = spec.Up.shape[0]
    k2 = k1 + spec.Yp.shape[0]
    k3 = k2 + spec.Uf.shape[0]
    return MV[:k1], MV[k1:k2], MV[k2:k3], MV[k3:]


def _csc(dense: np.ndarray, mask: np.ndarray):
    """``dense`` as CSC on the pattern ``mask`` (explicit zeros kept), with the rows and
    columns of its nonzeros in their order."""
    cols, rows = np.nonzero(mask.T)  # column-major: CSC's nonzero order
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=dense.shape[1]))])
    M = sp.csc_matrix((dense[rows, cols], rows, indptr), shape=dense.shape)
    return M, rows, cols
