"""The DeePC problem of DESIGN §4 written once in CasADi, in standard QP form.

Two exact formulations are built, both with the parameter vector

    p = [vec(u_ini); vec(y_ini); vec(y_ref); vec(u_ref); lambda_g; lambda_y]

(``vec`` is time-major: the row-major flatten of a ``(time, channels)`` array).

``ReducedPrimal`` (``reg_g`` in {"l2", "projection"}) — the optimal ``g`` lies in the row
space of ``M = [Up; Yp; Uf; Yf]`` (any component in ``null(M)`` only adds to the
regularizer), so ``g = V β`` with ``V`` an orthonormal basis of that row space solves the same
problem with ``rank(M) <= (m+p)L`` variables instead of ``Nc``.

``L1Dual`` (``reg_g = "l1"``) — the Fenchel dual of ``min_g λ_g‖g‖₁ + ψ(Mg)``, whose Hessian
and constraint matrix are constant and in which λ_g enters only the row bounds
``|Mᵀν| <= λ_g``; ``g`` is recovered from the multipliers of those rows.

Both are turned into ``min ½ zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u`` with
``ca.hessian``/``ca.jacobian``; ``A`` and ``C`` are constant, ``P`` has a few
parameter-dependent nonzeros, ``q, b, l, u`` depend on ``p``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sp

__all__ = [
    "ProblemSpec",
    "QPForm",
    "ReducedPrimal",
    "L1Dual",
    "build_qp",
    "deepc_cost",
    "row_space_basis",
]

INF = np.inf


@dataclass
class ProblemSpec:
    """Numeric description of one DeePC problem (data matrices, weights, bounds).

    :class:`deepc_casadi.DeePC` builds it from the data (``controller.spec``); the QP forms
    are built from it by :func:`build_qp`.

    Parameters
    ----------
    Up, Yp, Uf, Yf : ndarray
        Hankel blocks, shapes ``(m·T_ini, Nc)``, ``(p·T_ini, Nc)``, ``(m·N, Nc)``, ``(p·N, Nc)``.
    m, p, T_ini, N : int
        Inputs, outputs, past window and horizon.
    Q, R : ndarray
        Stage weights ``(p, p)`` and ``(m, m)``, symmetric positive semidefinite.
    reg_g, reg_y : str
        ``"l1" | "l2" | "projection"`` and ``"l1" | "l2"``.
    u_min, u_max, y_min, y_max : ndarray
        Per-channel bounds ``(m,)``/``(p,)``; ``±inf`` where absent.
    rank_rtol : float
        Relative singular-value tolerance for ranks and projectors.
    """

    Up: np.ndarray
    Yp: np.ndarray
    Uf: np.ndarray
    Yf: np.ndarray
    m: int
    p: int
    T_ini: int
    N: int
    Q: np.ndarray
    R: np.ndarray
    reg_g: str = "l1"
    reg_y: str = "l1"
    u_min: np.ndarray = field(default_factory=lambda: np.array([]))
    u_max: np.ndarray = field(default_factory=lambda: np.array([]))
    y_min: np.ndarray = field(default_factory=lambda: np.array([]))
    y_max: np.ndarray = field(default_factory=lambda: np.array([]))
    rank_rtol: float = 1e-10

    @property
    def Nc(self) -> int:
        """Number of Hankel columns ``T - L + 1`` (the length of ``g``)."""
        return self.Up.shape[1]

    @property
    def n_params(self) -> int:
        """Length of the parameter vector ``p``: ``(m + p)·(T_ini + N) + 2``."""
        return (self.m + self.p) * (self.T_ini + self.N) + 2

    def param_slices(self) -> dict[str, slice]:
        """Where each part of the parameter vector lies.

        Returns
        -------
        dict of str to slice
            ``u_ini``, ``y_ini``, ``y_ref``, ``u_ref`` (each time-major), ``lambda_g``,
            ``lambda_y``, in that order, covering ``p = [vec(u_ini); vec(y_ini);
            vec(y_ref); vec(u_ref); λ_g; λ_y]``.

        Examples
        --------
        >>> import numpy as np
        >>> z = np.zeros((0, 5))
        >>> spec = ProblemSpec(z, z, z, z, m=1, p=2, T_ini=2, N=3, Q=np.eye(2), R=np.eye(1))
        >>> sl = spec.param_slices()
        >>> sl["y_ini"], sl["lambda_y"], spec.n_params
        (slice(2, 6, None), slice(16, 17, None), 17)
        """
        m, p, Ti, N = self.m, self.p, self.T_ini, self.N
        sizes = [("u_ini", m * Ti), ("y_ini", p * Ti), ("y_ref", p * N), ("u_ref", m * N)]
        out, k = {}, 0
        for name, n in sizes:
            out[name] = slice(k, k + n)
            k += n
        out["lambda_g"] = slice(k, k + 1)
        out["lambda_y"] = slice(k + 1, k + 2)
        return out

    def stacked_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bounds over the horizon, time-major.

        Returns
        -------
        u_lo, u_hi : ndarray, shape (m·N,)
            Input bounds repeated at every step (``±inf`` where absent).
        y_lo, y_hi : ndarray, shape (p·N,)
            Output bounds likewise.
        """
        N = self.N
        return (
            np.tile(self.u_min, N),
            np.tile(self.u_max, N),
            np.tile(self.y_min, N),
            np.tile(self.y_max, N),
        )


def row_space_basis(X: np.ndarray, rtol: float) -> np.ndarray:
    """Orthonormal basis (columns) of the row space of ``X`` from a thin SVD.

    Parameters
    ----------
    X : ndarray, shape (r, c)
        The matrix.
    rtol : float
        Singular values ``s > rtol·s_max`` of ``X`` with its rows scaled to unit norm
        count towards the rank. Scaling the rows leaves the row space as it is and makes
        the rank independent of the units of each row: a channel measured in units 1e4
        times smaller keeps its directions (judged on ``X`` itself, their singular values
        would fall below the cut and exact data would be dropped).

    Returns
    -------
    ndarray, shape (c, rank)
        ``V`` with ``VᵀV = I``; ``V Vᵀ`` is the projector onto the row space
        (``pinv(X) X``). Zero columns for an all-zero ``X``.

    Examples
    --------
    >>> import numpy as np
    >>> V = row_space_basis(np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0]]), 1e-10)
    >>> V.shape, bool(np.allclose(np.abs(V.ravel()), [2**-0.5, 2**-0.5, 0.0]))
    ((3, 1), True)
    """
    # each row divided by its largest entry first: a norm of entries ~1e160 overflows
    big = np.abs(X).max(axis=1, initial=0.0)
    X = X[big > 0] / big[big > 0, None]
    X /= np.linalg.norm(X, axis=1)[:, None]
    if X.shape[0] == 0:
        return np.zeros((X.shape[1], 0))
    _, s, Vt = np.linalg.svd(X, full_matrices=False)
    r = int(np.sum(s > rtol * s[0]))
    return Vt[:r].T


def _psd_factor(W: np.ndarray) -> np.ndarray:
    """``F`` with ``FᵀF = W`` and full row rank, for a symmetric PSD ``W``.

    The rank is decided on ``D⁻¹WD⁻¹`` with ``D = diag(W)^½`` (unit diagonal), so that
    a weight written for channels in very different units, such as ``R = diag(1e8, 1e-8)``,
    keeps all its directions; zero diagonal entries (channels not weighted) drop out."""
    W = 0.5 * (W + W.T)
    d = np.sqrt(np.clip(np.diag(W), 0.0, None))
    on = np.flatnonzero(d > 0)
    F = np.zeros((0, W.shape[0]))
    if on.size:
        w, V = np.linalg.eigh(W[np.ix_(on, on)] / np.outer(d[on], d[on]))
        keep = w > 1e-14 * w.max()
        F = np.zeros((int(keep.sum()), W.shape[0]))
        F[:, on] = np.sqrt(w[keep])[:, None] * V[:, keep].T * d[on]
    return F


@dataclass
class QPForm:
    """A DeePC problem in the solver-ready form of this library.

    ``min ½ zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u``. ``P, A, C`` are scipy CSC matrices
    (``P`` full symmetric); the nonzeros ``P.data[P_var]`` and the vectors ``q, b, l, u``
    are the output of ``data_fn(p)``, concatenated in that order (see ``out_slices``).

    Parameters
    ----------
    kind : str
        ``"reduced"`` (:class:`ReducedPrimal`) or ``"l1_dual"`` (:class:`L1Dual`).
    n : int
        Number of QP variables ``z``.
    P : scipy.sparse.csc_matrix, shape (n, n)
        Hessian with its constant nonzeros filled in (the ``P_var`` entries are overwritten
        per step).
    A : scipy.sparse.csc_matrix, shape (n_eq, n)
        Equality constraint matrix (constant).
    C : scipy.sparse.csc_matrix, shape (n_in, n)
        Inequality row matrix (constant).
    P_var : ndarray of int
        Indices into ``P.data`` of the nonzeros that depend on the parameters.
    data_fn : casadi.Function
        ``p -> [P.data[P_var]; q; b; l; u]`` as an SX function (for symbolic use).
    eval_fn : casadi.Function
        The same map as the function that is code-generated and evaluated per step:
        ``data_fn`` itself, or, for large data that are affine in ``p``, ``d0 + J p`` with
        numeric ``d0`` and sparse ``J`` (:func:`_affine_evaluator`).
    out_slices : dict of str to slice
        Position of ``"P"``, ``"q"``, ``"b"``, ``"l"``, ``"u"`` in the output of ``data_fn``.
    z_slices : dict of str to slice
        Named blocks of ``z`` (e.g. ``"beta"``, ``"sigma"``; the dual's multipliers).
    extra : dict
        Form-specific data needed to recover ``g`` (e.g. the basis ``V``, the ``g`` rows).
    """

    kind: str
    n: int
    P: sp.csc_matrix
    A: sp.csc_matrix
    C: sp.csc_matrix
    P_var: np.ndarray
    data_fn: ca.Function
    eval_fn: ca.Function
    out_slices: dict[str, slice]
    z_slices: dict[str, slice]
    extra: dict

    @property
    def n_eq(self) -> int:
        """Number of equality rows (of ``A``)."""
        return self.A.shape[0]

    @property
    def n_in(self) -> int:
        """Number of inequality rows (of ``C``)."""
        return self.C.shape[0]


def _sym_params(spec: ProblemSpec) -> tuple[ca.MX, dict[str, ca.MX]]:
    p = ca.MX.sym("p", spec.n_params)
    parts = {k: p[s] for k, s in spec.param_slices().items()}
    return p, parts


def _affine_nonzeros(J_expr: ca.MX, P_nz: ca.MX, P_var: np.ndarray, p: ca.MX, P0_nz) -> ca.MX:
    """The parameter-dependent Hessian nonzeros ``P_nz[P_var]`` as an expression of ``p``.

    ``J_expr`` is the Jacobian of all nonzeros ``P_nz`` with respect to ``p``. When the
    selected ones are affine in ``p`` (λ_g and an ℓ2 slack's λ_y in the primal forms), they
    are written as ``P(0) + J p`` with numeric ``P(0)`` and ``J``. Expanding the symbolic
    Hessian instead folds every constant product of the data matrices into SX one scalar at
    a time: on the triple-mass-spring's ℓ2 form (232 variables) that took 25-68 s for 232
    outputs that are ``const + 2 λ_g``. Non-affine entries (the ℓ1 dual's ``1/λ_y`` block)
    keep the symbolic expression, which is small there.
    """
    if not P_var.size:
        return ca.MX(0, 1)
    rows = P_var.tolist()
    J_sel = J_expr[rows, :]
    if ca.depends_on(J_sel, p):
        return P_nz[rows]
    J = ca.Function("P_jac", [p], [J_sel])(np.zeros(p.numel()))
    return ca.DM(np.asarray(P0_nz)[P_var]) + ca.mtimes(J, p)


def _finalize(
    kind: str,
    spec: ProblemSpec,
    z: ca.MX,
    p: ca.MX,
    f: ca.MX,
    eq: ca.MX,
    ineq: ca.MX,
    lo: ca.MX,
    hi: ca.MX,
    z_slices: dict,
    extra: dict,
) -> QPForm:
    """Extract ``P, q, A, b, C, l, u`` from cost/constraint expressions and split constant
    from parameter-dependent parts."""
    n = z.numel()
    P_expr, grad = ca.hessian(f, z)
    zero = ca.DM.zeros(n, 1)
    grad_fn = ca.Function("grad", [z, p], [grad])
    q_expr = grad_fn(zero, p)
    A_expr = ca.jacobian(eq, z)
    C_expr = ca.jacobian(ineq, z)
    eq_fn = ca.Function("eq", [z, p], [eq])
    b_expr = -eq_fn(zero, p)
    in_fn = ca.Function("ineq", [z, p], [ineq])
    off = in_fn(zero, p)  # constant offset of the rows, moved into the bounds
    l_expr, u_expr = lo - off, hi - off

    for name, ex in (("A", A_expr), ("C", C_expr)):
        if ca.jacobian(ca.vec(ex), p).nnz() != 0:
            raise AssertionError(f"internal error: constraint matrix {name} depends on parameters")

    P_sp = P_expr.sparsity()
    # nonzeros of P that depend on p: only these are generated and updated per step
    P_nz = P_expr.nz[:] if P_sp.nnz() else ca.MX(0, 1)
    P_jac = ca.jacobian(P_nz, p)
    dep_rows = P_jac.sparsity().get_triplet()[0] if P_sp.nnz() else []
    P_var = np.unique(np.array(dep_rows, dtype=int))

    const_fn = ca.Function("const", [p], [P_expr, A_expr, C_expr])
    P0, A0, C0 = const_fn(np.zeros(spec.n_params))

    def csc(M: ca.DM, shape: tuple[int, int]) -> sp.csc_matrix:
        # CasADi stores compressed columns with sorted rows: the same nonzero order as CSC,
        # so nonzero k of the CasADi matrix is data[k] of this one (explicit zeros kept).
        s = M.sparsity()
        return sp.csc_matrix(
            (np.array(M.nonzeros(), dtype=float), np.array(s.row()), np.array(s.colind())),
            shape=shape,
        )

    P = csc(P0, (n, n))
    if P0.sparsity() != P_sp:
        raise AssertionError("internal error: Hessian pattern differs between evaluations")

    A = csc(A0, (eq.numel(), n))
    C = csc(C0, (ineq.numel(), n))

    P_out = _affine_nonzeros(P_jac, P_nz, P_var, p, P0.nonzeros())
    outs = [P_out, q_expr, b_expr, l_expr, u_expr]
    names = ["P", "q", "b", "l", "u"]
    out_slices, k = {}, 0
    for nm, ex in zip(names, outs, strict=True):
        out_slices[nm] = slice(k, k + ex.numel())
        k += ex.numel()
    # dense: a structurally zero block (q with Q = R = 0) would drop out of the nonzeros, and
    # the buffer that fills the arrays by these slices would read shifted entries
    data = ca.densify(ca.vertcat(*outs))
    data_mx = ca.Function("deepc_qp_data", [p], [data], ["p"], ["data"])
    data_fn = data_mx.expand()
    eval_fn = _affine_evaluator(data_fn)
    return QPForm(kind, n, P, A, C, P_var, data_fn, eval_fn, out_slices, z_slices, extra)


def symbol_for(fn: ca.Function, name: str = "p") -> ca.SX | ca.MX:
    """A symbol of the size of ``fn``'s input, of the kind ``fn`` can be called on (an MX
    function, such as a table product, takes no SX)."""
    return (ca.MX if fn.is_a("MXFunction") else ca.SX).sym(name, fn.numel_in(0))


#: SX instructions above which affine QP data are evaluated as ``d0 + J p`` (about the size
#: whose straight-line C gcc compiles only at -O0 in acceptable time, codegen.py)
AFFINE_MIN_INSTRUCTIONS = 12_000


def _affine_evaluator(data_fn: ca.Function) -> ca.Function:
    """``data_fn``, or ``p -> d0 + J p`` (an MX function with numeric ``d0`` and sparse
    ``J``) when the data are affine in ``p`` and the straight-line code is large.

    The expanded function computes every entry from the data matrices with its own products:
    on the triple-mass-spring's ℓ2 form 133 541 instructions, 3.2 MB of C compiled at -O0
    (10-25 s) for 168 µs per call. Its Jacobian has 44 252 nonzeros; as a sparse product with
    constant arrays the C is 1.3 MB, mostly numbers, compiled at -O2 in 2 s, for ~30 µs per
    call. On small forms the straight-line code is faster (the paper's ℓ2 form: 2.1 µs
    against 3.4 µs), hence the size limit; non-affine data (the ℓ1 dual's ``1/λ_y``) keep it.
    """
    n_instr = data_fn.n_instructions()
    if n_instr <= AFFINE_MIN_INSTRUCTIONS:
        return data_fn
    n = data_fn.numel_in(0)
    p_sx = ca.SX.sym("p", n)
    if not ca.is_linear(data_fn(p_sx), p_sx):  # CasADi's "linear": of degree <= 1
        return data_fn
    zero = np.zeros(n)
    d0 = data_fn(zero)
    # forward derivatives along the n unit directions give the Jacobian of an affine map to
    # round-off, in 0.1 s on the spring (a symbolic Jacobian took 5 s)
    J = data_fn.forward(1).map(n)(np.zeros((n, n)), ca.repmat(d0, 1, n), np.eye(n))
    J = ca.sparsify(ca.DM(J))
    if J.nnz() >= n_instr:
        return data_fn
    p = ca.MX.sym("p", n)
    affine = ca.densify(ca.DM(d0) + ca.mtimes(J, p))
    return ca.Function(data_fn.name(), [p], [affine], ["p"], ["data"])


class ReducedPrimal:
    """Exact subspace form for ``reg_g`` in {"l2", "projection"}: ``g = V β``."""

    @staticmethod
    def build(spec: ProblemSpec) -> QPForm:
        """Write the problem in this form and extract its QP data.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        QPForm
        """
        M = np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf])
        V = row_space_basis(M, spec.rank_rtol)
        r = V.shape[1]
        Ti, N, pp = spec.T_ini, spec.N, spec.p
        UpV, YpV, UfV, YfV = spec.Up @ V, spec.Yp @ V, spec.Uf @ V, spec.Yf @ V
        if spec.reg_g == "l2":
            W = None
        else:
            Vphi = row_space_basis(np.vstack([spec.Up, spec.Yp, spec.Uf]), spec.rank_rtol)
            G = V.T @ Vphi
            W = np.eye(r) - G @ G.T
            W = 0.5 * (W + W.T)
        Qb = np.kron(np.eye(N), spec.Q)
        Rb = np.kron(np.eye(N), spec.R)

        p, par = _sym_params(spec)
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
        extra = {"V": V, "rank": r}
        return _finalize("reduced", spec, z, p, f, eq, ineq, lo_v, hi_v, z_slices, extra)

    @staticmethod
    def recover(form: QPForm, spec: ProblemSpec, x, y, zin, params):
        """``(g, σ_y)`` of the DeePC problem from a solution of this form.

        Parameters
        ----------
        form : QPForm
            The form that was solved.
        spec : ProblemSpec
            The problem it was built from.
        x : ndarray, shape (n,)
            Primal solution ``z``.
        y : ndarray, shape (n_eq,)
            Multipliers of the equality rows.
        zin : ndarray, shape (n_in,)
            Multipliers of the inequality rows (positive at an active upper bound).
        params : ndarray, shape (n_params,)
            The parameter vector the QP data were evaluated at.

        Returns
        -------
        g : ndarray, shape (Nc,)
        sigma : ndarray, shape (p·T_ini,)
            Time-major slack on ``y_ini``.
        """
        V = form.extra["V"]
        g = V @ x[form.z_slices["beta"]]
        if "sigma" in form.z_slices:
            sigma = x[form.z_slices["sigma"]]
        else:
            sigma = x[form.z_slices["s_plus"]] - x[form.z_slices["s_minus"]]
        return g, sigma


def _dual_scaling(spec: ProblemSpec, z_slices: dict, sel: dict) -> np.ndarray:
    """Scale ``d`` of the dual's variables (``ν = d·z``), from the norms of their columns.

    A multiplier of the u_ini, y_ini or bound rows enters ``Mᵀν`` through one data row, so
    its size is the inverse of that row's: outputs read in units 1000 times larger (the
    same problem in ``g``) made those multipliers 1000 times larger, and with the solvers'
    absolute tolerances proxqp, DAQP and OSQP then solved 0-1 of 20 windows that they solve
    at the original units. Variables whose column norm lies more than 8 times away from 1
    are scaled by the power of 2 nearest to its inverse (exact in floating point); the
    others, and the η factors of the tracking terms, which the weights make unit-free,
    keep ``d = 1``, so that data of ordinary scale give the same QP as without scaling.
    """
    d = np.ones(sum(sl.stop - sl.start for sl in z_slices.values()))
    uf, yf = np.linalg.norm(spec.Uf, axis=1), np.linalg.norm(spec.Yf, axis=1)
    norms = {
        "nu_up": np.linalg.norm(spec.Up, axis=1),
        "nu_yp": np.linalg.norm(spec.Yp, axis=1),
        "mu_u_hi": uf[sel["mu_u_hi"]],
        "mu_u_lo": uf[sel["mu_u_lo"]],
        "mu_y_hi": yf[sel["mu_y_hi"]],
        "mu_y_lo": yf[sel["mu_y_lo"]],
    }
    for nm, nr in norms.items():
        e = -np.log2(np.where(nr > 0.0, nr, 1.0))  # an all-zero row: nothing to scale
        d[z_slices[nm]] = np.where(np.abs(e) > 3.0, 2.0 ** np.round(e), 1.0)
    return d


class L1Dual:
    """Fenchel dual of the ℓ1-regularized problem (``reg_g = "l1"``).

    Variables ``ν1`` (u_ini rows), ``ν2`` (y_ini rows), ``η_u``, ``η_y`` (factors of the
    tracking terms, ``ν3 = F_uᵀη_u + μ_u``, ``ν4 = F_yᵀη_y + μ_y``) and ``μ ≥ 0`` for every
    finite bound. ``J* = -min ψ*(ν)`` over ``|Mᵀν| <= λ_g`` (and ``|ν2| <= λ_y`` for an ℓ1
    slack); ``g`` is minus the multiplier of the ``|Mᵀν| <= λ_g`` rows. The QP variables
    are ``ν``, ``μ`` divided by a power-of-2 scale where their data rows are far from unit
    norm (:func:`_dual_scaling`); the row multipliers, and so ``g``, are not affected.
    """

    @staticmethod
    def build(spec: ProblemSpec) -> QPForm:
        """Write the problem in this form and extract its QP data.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        QPForm
        """
        Ti, N, m, pp = spec.T_ini, spec.N, spec.m, spec.p
        Qb = np.kron(np.eye(N), spec.Q)
        Rb = np.kron(np.eye(N), spec.R)
        Fu, Fy = _psd_factor(Rb), _psd_factor(Qb)
        u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
        p, par = _sym_params(spec)

        blocks = [
            ("nu_up", m * Ti),
            ("nu_yp", pp * Ti),
            ("eta_u", Fu.shape[0]),
            ("eta_y", Fy.shape[0]),
        ]
        sel = {}
        for nm, b in (("mu_u_hi", u_hi), ("mu_u_lo", u_lo), ("mu_y_hi", y_hi), ("mu_y_lo", y_lo)):
            sel[nm] = np.flatnonzero(np.isfinite(b))
            blocks.append((nm, sel[nm].size))
        z_slices, k = {}, 0
        for nm, n in blocks:
            z_slices[nm] = slice(k, k + n)
            k += n
        n = k
        z = ca.MX.sym("z", n)
        d = _dual_scaling(spec, z_slices, sel)
        # unscaled blocks keep the plain symbol: ordinary data give the very same QP
        v = {nm: z[s] if np.all(d[s] == 1.0) else ca.DM(d[s]) * z[s] for nm, s in z_slices.items()}

        def embed(idx: np.ndarray, size: int) -> ca.DM:
            E = np.zeros((size, idx.size))
            E[idx, np.arange(idx.size)] = 1.0
            return ca.DM(E)

        nu3 = (
            ca.mtimes(ca.DM(Fu.T), v["eta_u"])
            + ca.mtimes(embed(sel["mu_u_hi"], m * N), v["mu_u_hi"])
            - ca.mtimes(embed(sel["mu_u_lo"], m * N), v["mu_u_lo"])
        )
        nu4 = (
            ca.mtimes(ca.DM(Fy.T), v["eta_y"])
            + ca.mtimes(embed(sel["mu_y_hi"], pp * N), v["mu_y_hi"])
            - ca.mtimes(embed(sel["mu_y_lo"], pp * N), v["mu_y_lo"])
        )
        # Not rescaled by λ_g on purpose: with z = ν/λ_g the tracking terms get weight λ_g and
        # noise-free (rank-deficient) data leave almost-unbounded directions for small λ_g
        # (proxsuite and daqp then report dual infeasibility); unscaled, λ_g stays in the bounds.
        lam_g = par["lambda_g"]
        lin = (
            ca.dot(v["nu_up"], par["u_ini"])
            + ca.dot(v["nu_yp"], par["y_ini"])
            + ca.dot(v["eta_u"], ca.mtimes(ca.DM(Fu), par["u_ref"]))
            + ca.dot(v["eta_y"], ca.mtimes(ca.DM(Fy), par["y_ref"]))
            + ca.dot(v["mu_u_hi"], ca.DM(u_hi[sel["mu_u_hi"]]))
            - ca.dot(v["mu_u_lo"], ca.DM(u_lo[sel["mu_u_lo"]]))
            + ca.dot(v["mu_y_hi"], ca.DM(y_hi[sel["mu_y_hi"]]))
            - ca.dot(v["mu_y_lo"], ca.DM(y_lo[sel["mu_y_lo"]]))
        )
        quad = 0.25 * ca.dot(v["eta_u"], v["eta_u"]) + 0.25 * ca.dot(v["eta_y"], v["eta_y"])
        if spec.reg_y == "l2":
            quad += ca.dot(v["nu_yp"], v["nu_yp"]) / (4.0 * par["lambda_y"])
        f = lin + quad
        Mt_nu = (
            ca.mtimes(ca.DM(spec.Up.T), v["nu_up"])
            + ca.mtimes(ca.DM(spec.Yp.T), v["nu_yp"])
            + ca.mtimes(ca.DM(spec.Uf.T), nu3)
            + ca.mtimes(ca.DM(spec.Yf.T), nu4)
        )
        Nc = spec.Nc
        rows = [Mt_nu]
        lo = [-lam_g * ca.DM.ones(Nc)]
        hi = [lam_g * ca.DM.ones(Nc)]
        if spec.reg_y == "l1":
            rows.append(v["nu_yp"])
            lo.append(-par["lambda_y"] * ca.DM.ones(pp * Ti))
            hi.append(par["lambda_y"] * ca.DM.ones(pp * Ti))
        n_mu = sum(sel[k].size for k in sel)
        if n_mu:
            mu = ca.vertcat(*[v[k] for k in ("mu_u_hi", "mu_u_lo", "mu_y_hi", "mu_y_lo")])
            rows.append(mu)
            lo.append(ca.DM.zeros(n_mu))
            hi.append(ca.DM.inf(n_mu))
        ineq = ca.vertcat(*rows)
        extra = {"Fu": Fu, "Fy": Fy, "g_rows": slice(0, Nc), "z_scale": d}
        return _finalize(
            "l1_dual",
            spec,
            z,
            p,
            f,
            ca.MX(0, 1),
            ineq,
            ca.vertcat(*lo),
            ca.vertcat(*hi),
            z_slices,
            extra,
        )

    @staticmethod
    def recover(form: QPForm, spec: ProblemSpec, x, y, zin, params):
        """``(g, σ_y)`` of the DeePC problem from a solution of this form.

        Parameters
        ----------
        form : QPForm
            The form that was solved.
        spec : ProblemSpec
            The problem it was built from.
        x : ndarray, shape (n,)
            Primal solution ``z``.
        y : ndarray, shape (n_eq,)
            Multipliers of the equality rows.
        zin : ndarray, shape (n_in,)
            Multipliers of the inequality rows (positive at an active upper bound).
        params : ndarray, shape (n_params,)
            The parameter vector the QP data were evaluated at.

        Returns
        -------
        g : ndarray, shape (Nc,)
        sigma : ndarray, shape (p·T_ini,)
            Time-major slack on ``y_ini``.
        """
        g = -zin[form.extra["g_rows"]]
        sl = spec.param_slices()
        sigma = spec.Yp @ g - params[sl["y_ini"]]
        return g, sigma


def build_qp(spec: ProblemSpec) -> QPForm:
    """Build the exact QP form that suits ``spec.reg_g``.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.

    Returns
    -------
    QPForm
        :class:`L1Dual` for ``reg_g = "l1"``, :class:`ReducedPrimal` otherwise.
    """
    if spec.reg_g == "l1":
        return L1Dual.build(spec)
    return ReducedPrimal.build(spec)


def formulation_of(form: QPForm):
    return L1Dual if form.kind == "l1_dual" else ReducedPrimal


def deepc_cost(
    spec: ProblemSpec,
    g: np.ndarray,
    sigma: np.ndarray,
    params: np.ndarray,
    phi_basis: np.ndarray | None = None,
) -> float:
    """``J(g, σ_y)`` of DESIGN §4, constants included, no factor ½ (numpy, for checks).

    Parameters
    ----------
    spec : ProblemSpec
        The problem (data blocks, weights, regularizers).
    g : ndarray, shape (Nc,)
        Hankel combination.
    sigma : ndarray, shape (p·T_ini,)
        Slack on the past outputs, time-major.
    params : ndarray, shape (n_params,)
        Parameter vector (references and weights; see :meth:`ProblemSpec.param_slices`).
    phi_basis : ndarray, shape (Nc, r), optional
        Orthonormal basis of the row space of ``[Up; Yp; Uf]``, needed for
        ``reg_g = "projection"`` (``‖(I - Π)g‖² = ‖g - VVᵀg‖²``).

    Returns
    -------
    float
        ``Σ_k ‖y_k - r_k‖²_Q + ‖u_k - u_r,k‖²_R + λ_g reg_g(g) + λ_y reg_y(σ_y)``.
    """
    sl = spec.param_slices()
    N = spec.N
    ey = (spec.Yf @ g - params[sl["y_ref"]]).reshape(N, spec.p)
    eu = (spec.Uf @ g - params[sl["u_ref"]]).reshape(N, spec.m)
    J = float(np.einsum("ki,ij,kj->", ey, spec.Q, ey) + np.einsum("ki,ij,kj->", eu, spec.R, eu))
    lam_g = float(params[sl["lambda_g"]][0])
    lam_y = float(params[sl["lambda_y"]][0])
    if spec.reg_g == "l1":
        J += lam_g * float(np.abs(g).sum())
    elif spec.reg_g == "l2":
        J += lam_g * float(g @ g)
    else:
        h = g - phi_basis @ (phi_basis.T @ g)
        J += lam_g * float(h @ h)
    J += lam_y * float(np.abs(sigma).sum() if spec.reg_y == "l1" else sigma @ sigma)
    return J
