"""The DeePC problem description and the tools that turn it into QP data.

:class:`ProblemSpec` describes one DeePC problem (data blocks, weights, bounds, regularizers;
docs/problem.md); its :meth:`~ProblemSpec.terms` list the cost and constraint terms, each of
which knows its own value ``J`` part (:class:`DeePCCost`). The QP forms
(:mod:`deepc_casadi.forms`) write the problem symbolically with the parameter vector

    p = [vec(u_ini); vec(y_ini); vec(y_ref); vec(u_ref); lambda_g; lambda_y]

(``vec`` is time-major: the row-major flatten of a ``(time, channels)`` array) and call
:func:`qp_data` to turn the cost and constraint expressions into
``min ½ zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u`` with ``ca.hessian``/``ca.jacobian``;
``A`` and ``C`` are constant, ``P`` has a few parameter-dependent nonzeros, ``q, b, l, u``
depend on ``p``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sp

__all__ = [
    "ProblemSpec",
    "QPData",
    "DeePCCost",
    "Tracking",
    "GRegularizer",
    "SlackRegularizer",
    "InputBounds",
    "OutputBounds",
    "RateWeight",
    "SoftOutputBounds",
    "InputSlack",
    "ProjectionPenalty",
    "ExtraCost",
    "Constraint",
    "qp_data",
    "psd_factor",
    "row_space_basis",
    "row_space",
    "RowSpace",
    "sym_params",
    "symbol_for",
]

INF = np.inf


@dataclass
class ProblemSpec:
    """Numeric description of one DeePC problem (data matrices, weights, bounds).

    :class:`deepc_casadi.DeePC` builds it from the data (``controller.spec``); the QP forms
    (:func:`deepc_casadi.forms.build_qp`) are built from it.

    The problem is the list of :meth:`terms`; a QP form writes each of them.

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
    R_delta : ndarray or None
        Input-rate weight ``(m, m)`` (None: no rate cost).
    du_min, du_max : ndarray or None
        Input-rate limits ``(m,)`` (None: none; ``±inf`` where absent).
    y_bounds : {"hard", "soft"}
        Output bounds as constraints, or softened with slacks ``s >= 0`` costing
        ``lambda_s·‖s‖₁``.
    lambda_s : float
        Weight of the soft bounds' slacks.
    lambda_u, reg_u : float or None, {"l1", "l2"}
        A slack on ``u_ini`` (``Up g = u_ini + σ_u``, cost ``λ_u reg_u(σ_u)``); None: hard.
    hard_window : bool
        ``Yp g = y_ini`` exactly (``lambda_y=None``): no slack ``σ_y``.
    lambda_proj : float
        Weight of the second regularizer ``‖(I - Π)g‖²`` (0: none).
    terminal_steps : int
        The last ``terminal_steps`` plan steps are pinned to the references.
    per_call_bounds : bool
        The bounds are parameters (per call) even without another general term.
    extra : deepc_casadi.general.ExtraTerms or None
        The user's quadratic cost and affine constraints.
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
    R_delta: np.ndarray | None = None
    du_min: np.ndarray | None = None
    du_max: np.ndarray | None = None
    y_bounds: str = "hard"
    lambda_s: float = 1e4
    lambda_u: float | None = None
    reg_u: str = "l1"
    hard_window: bool = False
    lambda_proj: float = 0.0
    terminal_steps: int = 0
    per_call_bounds: bool = False
    extra: object = None

    def general_terms(self) -> list[str]:
        """The names of the general problem's terms this problem has (docs/problem.md).

        Returns
        -------
        list of str
            Empty for the basic problem, which the fast forms solve as before.
        """
        has = {
            "R_delta": self.R_delta is not None and bool(np.any(self.R_delta)),
            "du_min/du_max": self.du_min is not None
            and bool(np.any(np.isfinite(self.du_min)) or np.any(np.isfinite(self.du_max))),
            "y_bounds='soft'": self.y_bounds == "soft",
            "lambda_u": self.lambda_u is not None,
            "lambda_y=None": self.hard_window,
            "lambda_proj": self.lambda_proj > 0,
            "terminal_steps": self.terminal_steps > 0,
            "per-call bounds": self.per_call_bounds,
            "extra_cost": self.extra is not None and self.extra.has_cost,
            "extra_constraints": self.extra is not None and self.extra.n_cons > 0,
        }
        return [k for k, v in has.items() if v]

    def is_basic(self) -> bool:
        """True when the problem has none of the general terms (:meth:`general_terms`).

        Returns
        -------
        bool
        """
        return not self.general_terms()

    @property
    def bound_params(self) -> bool:
        """Whether the bounds are parameters: on every problem with a general term."""
        return not self.is_basic()

    @property
    def n_extra(self) -> int:
        """Length of the user terms' parameter block (0 without one)."""
        return 0 if self.extra is None else self.extra.n_params

    @property
    def Nc(self) -> int:
        """Number of Hankel columns ``T - L + 1`` (the length of ``g``)."""
        return self.Up.shape[1]

    @property
    def n_params(self) -> int:
        """Length of the parameter vector ``p``: ``(m + p)·(T_ini + N) + 2``, plus
        ``2(m + p)·N`` per-call bounds and the user terms' parameters on a general problem."""
        sl = self.param_slices()
        return max(s.stop for s in sl.values())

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
        k += 2
        extra = [("u_lo", m * N), ("u_hi", m * N), ("y_lo", p * N), ("y_hi", p * N)]
        for name, n in (extra if self.bound_params else []) + [("extra", self.n_extra)]:
            if n:
                out[name] = slice(k, k + n)
                k += n
        return out

    def _slices_cache(self) -> dict[str, slice]:
        # read per step by the soft bounds' cost: the slices of a built problem do not change
        if "_sl" not in self.__dict__:
            self.__dict__["_sl"] = self.param_slices()
        return self.__dict__["_sl"]

    def plan_bounds(self, prm: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """Bounds over the horizon at the parameters ``prm`` (time-major): the per-call
        values where the bounds are parameters, else :meth:`stacked_bounds`.

        Parameters
        ----------
        prm : ndarray, optional
            The parameter vector.

        Returns
        -------
        u_lo, u_hi, y_lo, y_hi : ndarray
        """
        if prm is None or not self.bound_params:
            return self.stacked_bounds()
        sl = self._slices_cache()
        return tuple(prm[sl[k]] for k in ("u_lo", "u_hi", "y_lo", "y_hi"))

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

    def terms(self) -> tuple:
        """The cost and constraint terms of this problem, in the order the forms write them.

        Returns
        -------
        tuple
            :class:`Tracking`, :class:`GRegularizer`, :class:`SlackRegularizer` (the
            past-window equalities ``Up g = u_ini``, ``Yp g = y_ini + σ_y`` with their
            slack), :class:`InputBounds` and :class:`OutputBounds`.
        """
        if self.is_basic():
            return (
                Tracking(self.Q, self.R),
                GRegularizer(self.reg_g),
                SlackRegularizer(self.reg_y),
                InputBounds(self.u_min, self.u_max),
                OutputBounds(self.y_min, self.y_max),
            )
        out = [Tracking(self.Q, self.R), GRegularizer(self.reg_g)]
        out.append(Constraint("hard_window") if self.hard_window else SlackRegularizer(self.reg_y))
        if self.lambda_u is not None:
            out.append(InputSlack(self.lambda_u, self.reg_u))
        out.append(InputBounds(self.u_min, self.u_max))
        if self.y_bounds == "soft":
            out.append(SoftOutputBounds(self.lambda_s))
        else:
            out.append(OutputBounds(self.y_min, self.y_max))
        if self.R_delta is not None and np.any(self.R_delta):
            out.append(RateWeight(self.R_delta))
        if "du_min/du_max" in self.general_terms():
            out.append(Constraint("rate_limits"))
        if self.lambda_proj > 0:
            out.append(ProjectionPenalty(self.lambda_proj))
        if self.terminal_steps:
            out.append(Constraint("terminal"))
        if self.extra is not None and self.extra.has_cost:
            out.append(ExtraCost(self.extra))
        if self.extra is not None and self.extra.n_cons:
            out.append(Constraint("extra_constraints"))
        return tuple(out)


def row_space_basis(X: np.ndarray, rtol: float) -> np.ndarray:
    """Orthonormal basis (columns) of the row space of ``X`` (:func:`row_space`).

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
    return row_space(X, rtol).V


class RowSpace:
    """The row space of a matrix ``X`` (:func:`row_space`): its rank, ``X V`` and the
    orthonormal basis ``V``, formed on first use where it is ``X̃ᵀ R⁻¹`` (``X̃ᵀ = Q R``,
    ``X̃`` the row-scaled ``X``): products with ``V`` need no ``V``.

    Parameters
    ----------
    XV : ndarray, shape (r, rank)
        ``X @ V``.
    V : ndarray or None
        The basis when formed, else None (then ``Xs`` and ``R`` define it).
    Xs : ndarray, shape (k, c), optional
        The row-scaled ``X`` (its nonzero rows).
    R : ndarray, shape (k, k), optional
        The triangular factor of ``Xsᵀ = Q R``.

    Attributes
    ----------
    rank : int
        The number of columns of ``V``.
    XV : ndarray, shape (r, rank)
        ``X @ V``.
    """

    def __init__(self, XV: np.ndarray, V: np.ndarray | None, Xs=None, R=None) -> None:
        self.XV, self.rank = XV, XV.shape[1]
        self._V, self._Xs = V, Xs
        self._Rinv = None
        if V is None and R is not None:
            from scipy.linalg.lapack import dtrtri

            # R⁻¹ once (r³/3): a product per step instead of a triangular solve's overhead
            Rinv, info = dtrtri(np.asfortranarray(R), lower=0)
            if info != 0:
                raise np.linalg.LinAlgError(f"dtrtri failed (info {info}): R is singular")
            self._Rinv = np.ascontiguousarray(Rinv)

    @property
    def V(self) -> np.ndarray:
        """The basis, ``(c, rank)`` with ``VᵀV = I`` (formed once)."""
        if self._V is None:
            self._V = self._Xs.T @ self._Rinv
        return self._V

    def combine(self, beta: np.ndarray) -> np.ndarray:
        """``V @ beta``.

        Parameters
        ----------
        beta : ndarray, shape (rank,) or (rank, k)

        Returns
        -------
        ndarray, shape (c,) or (c, k)
        """
        if self._V is not None:
            return self._V @ beta
        # ndarray.dot: the same BLAS products as @ (same bits) at less call overhead per step
        return self._Xs.T.dot(self._Rinv.dot(beta))

    def coordinates(self, g: np.ndarray) -> np.ndarray:
        """``Vᵀ @ g``.

        Parameters
        ----------
        g : ndarray, shape (c,)

        Returns
        -------
        ndarray, shape (rank,)
        """
        if self._V is not None:
            return self._V.T @ g
        return self._Rinv.T @ (self._Xs @ g)


def row_space(X: np.ndarray, rtol: float) -> RowSpace:
    """The row space of ``X``: an orthonormal basis ``V`` and the product ``X V``.

    From the QR factorization ``X̃ᵀ = Q R`` of ``X̃``, ``X`` with its rows scaled to unit
    norm: where ``R`` is clearly of full rank (:func:`~deepc_casadi.hankel.clearly_full_rank`)
    ``V = Q = X̃ᵀ R⁻¹`` (not formed: :class:`RowSpace`) and ``X̃ V = Rᵀ``; else the
    singular values of ``R`` (those of ``X̃``) give the rank by the rule of
    :func:`row_space_basis` and ``V = Q W``, ``W`` the leading left singular vectors of
    ``R``. The triangular factor alone costs a
    fraction of a thin SVD of the wide ``X`` (docs/performance.md, "New data without
    compiling"), and ``X V`` needs no product.

    Parameters
    ----------
    X : ndarray, shape (r, c)
        The matrix.
    rtol : float
        The rank's relative cut (:func:`row_space_basis`).

    Returns
    -------
    RowSpace
    """
    from scipy.linalg.lapack import dgeqrf, dorgqr

    from .hankel import clearly_full_rank

    X = np.asarray(X, float)
    # each row divided by its largest entry first: a norm of entries ~1e160 overflows
    big = np.abs(X).max(axis=1, initial=0.0)
    keep = big > 0
    Xs = X[keep] / big[keep, None]
    norm = np.linalg.norm(Xs, axis=1)
    Xs /= norm[:, None]
    if Xs.shape[0] == 0:
        return RowSpace(np.zeros((X.shape[0], 0)), np.zeros((X.shape[1], 0)))
    k = Xs.shape[0]
    # Householder QR of X̃ᵀ; its Q is formed only where the rank is in doubt
    A = np.array(Xs.T, order="F")  # a copy: geqrf overwrites it, Xs is kept
    lwork = int(dgeqrf(A, lwork=-1)[2][0])  # the blocked algorithm's workspace
    qr, tau, _, info = dgeqrf(A, lwork=max(lwork, 1), overwrite_a=True)
    if info != 0:  # pragma: no cover - LAPACK's argument errors
        raise np.linalg.LinAlgError(f"dgeqrf failed (info {info})")
    kk = min(Xs.shape)
    R = np.triu(qr[:kk])
    V = None
    if clearly_full_rank(Xs, rtol, R):
        XsV = R.T
    else:
        Qa = np.asfortranarray(qr[:, :kk])
        Q = dorgqr(Qa, tau, lwork=max(int(dorgqr(Qa, tau, lwork=-1)[1][0]), 1))[0]
        # ill-conditioned or deficient: the singular vectors' basis, whose β separates the
        # scales (a QP on Q itself failed its optimality gap on low-rank data)
        U, s, _ = np.linalg.svd(R, full_matrices=False)
        r = int(np.sum(s > rtol * s[0]))
        V, XsV = Q @ U[:, :r], R.T @ U[:, :r]
    XV = np.zeros((X.shape[0], XsV.shape[1]))
    XV[keep] = XsV * (big[keep] * norm)[:, None]
    return RowSpace(XV, V, Xs if V is None else None, R if V is None and k else None)


def psd_factor(W: np.ndarray) -> np.ndarray:
    """``F`` with ``FᵀF = W`` and full row rank, for a symmetric PSD ``W``.

    The rank is decided on ``D⁻¹WD⁻¹`` with ``D = diag(W)^½`` (unit diagonal), so that
    a weight written for channels in very different units, such as ``R = diag(1e8, 1e-8)``,
    keeps all its directions; zero diagonal entries (channels not weighted) drop out.

    Parameters
    ----------
    W : ndarray, shape (n, n)
        The weight.

    Returns
    -------
    ndarray, shape (r, n)
        ``F``.
    """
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


def sym_params(spec: ProblemSpec) -> tuple[ca.MX, dict[str, ca.MX]]:
    """The symbolic parameter vector of ``spec`` and its named parts.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.

    Returns
    -------
    p : casadi.MX
        ``(n_params, 1)`` symbol.
    parts : dict of str to casadi.MX
        ``p`` sliced by :meth:`ProblemSpec.param_slices`.
    """
    p = ca.MX.sym("p", spec.n_params)
    parts = {k: p[s] for k, s in spec.param_slices().items()}
    return p, parts


def _affine_nonzeros(J_expr: ca.MX, P_nz: ca.MX, P_var: np.ndarray, p: ca.MX, P0_nz) -> ca.MX:
    """The parameter-dependent Hessian nonzeros ``P_nz[P_var]`` as an expression of ``p``.

    ``J_expr`` is the Jacobian of all nonzeros ``P_nz`` with respect to ``p``. When the
    selected ones are affine in ``p`` (λ_g and an ℓ2 slack's λ_y in the primal forms), they
    are written as ``P(0) + J p`` with numeric ``P(0)`` and ``J``: expanding the symbolic
    Hessian instead folds every constant product of the data matrices into SX one scalar at
    a time, slow on large forms (docs/performance.md, "Figures behind the code"). Non-affine
    entries (the ℓ1 dual's ``1/λ_y`` block) keep the symbolic expression, small there.
    """
    if not P_var.size:
        return ca.MX(0, 1)
    rows = P_var.tolist()
    J_sel = J_expr[rows, :]
    if ca.depends_on(J_sel, p):
        return P_nz[rows]
    J = ca.Function("P_jac", [p], [J_sel])(np.zeros(p.numel()))
    return ca.DM(np.asarray(P0_nz)[P_var]) + ca.mtimes(J, p)


def _matrices_at_zero(z, p, P_expr, A_expr, C_expr, P_const):
    """``P`` (plus the numeric block ``P_const`` of the first variables), ``A``, ``C`` free of
    ``z``: derivatives of a called Function (the user terms) keep its inputs as symbols."""
    if P_const is not None:
        n = z.numel()
        c, r = np.nonzero(P_const.T)  # column-major: CasADi's nonzero order
        sp_ = ca.Sparsity.triplet(n, n, r.tolist(), c.tolist())
        P_expr = P_expr + ca.DM(sp_, P_const[r, c])
    mats = ca.vertcat(ca.vec(P_expr), ca.vec(A_expr), ca.vec(C_expr))
    if any(not ca.is_equal(v, p) for v in ca.symvar(mats)):
        zero = ca.DM.zeros(z.numel(), 1)
        return ca.Function("PAC", [z, p], [P_expr, A_expr, C_expr])(zero, p)
    return P_expr, A_expr, C_expr


@dataclass
class QPData:
    """The QP data of a form, extracted from its expressions by :func:`qp_data`.

    ``min ½ zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u``; ``P, A, C`` are scipy CSC matrices
    (``P`` full symmetric) and the nonzeros ``P.data[P_var]`` and the vectors ``q, b, l, u``
    are the output of ``data_fn(p)``, concatenated in that order (``out_slices``).

    Attributes
    ----------
    n : int
        Number of QP variables ``z``.
    P, A, C : scipy.sparse.csc_matrix
        Hessian (constant nonzeros filled in), equality and inequality matrices (constant).
    P_var : ndarray of int
        Indices into ``P.data`` of the nonzeros that depend on the parameters.
    data_fn : casadi.Function
        ``p -> [P.data[P_var]; q; b; l; u]`` as an SX function (for symbolic use).
    eval_fn : casadi.Function
        The same map as the function that is code-generated and evaluated per step:
        ``data_fn`` itself, or, for large affine data, ``d0 + J p`` (:func:`_affine_evaluator`).
    out_slices : dict of str to slice
        Position of ``"P"``, ``"q"``, ``"b"``, ``"l"``, ``"u"`` in the output of ``data_fn``.
    """

    n: int
    P: sp.csc_matrix
    A: sp.csc_matrix
    C: sp.csc_matrix
    P_var: np.ndarray
    data_fn: ca.Function
    eval_fn: ca.Function
    out_slices: dict[str, slice]


def qp_data(
    spec: ProblemSpec,
    z: ca.MX,
    p: ca.MX,
    f: ca.MX,
    eq: ca.MX,
    ineq: ca.MX,
    lo: ca.MX,
    hi: ca.MX,
    P_const: np.ndarray | None = None,
) -> QPData:
    """Extract ``P, q, A, b, C, l, u`` from cost and constraint expressions.

    Parameters
    ----------
    spec : ProblemSpec
        The problem (its parameter count).
    z, p : casadi.MX
        The QP variables and the parameter vector (:func:`sym_params`).
    f : casadi.MX
        The cost, quadratic in ``z``.
    eq : casadi.MX
        Equality rows ``eq(z, p) = 0``, affine in ``z``.
    ineq, lo, hi : casadi.MX
        Inequality rows ``lo <= ineq(z, p) <= hi``.
    P_const : ndarray, optional
        A constant Hessian block of the first variables added to the Hessian of ``f`` (a
        large numeric quadratic is given here: CasADi's symbolic Hessian of it is slow).

    Returns
    -------
    QPData
        Constant and parameter-dependent parts split.

    Raises
    ------
    AssertionError
        If a constraint matrix depends on the parameters (an internal error of a form).
    """
    n = z.numel()
    P_expr, grad = ca.hessian(f, z)
    zero = ca.DM.zeros(n, 1)
    grad_fn = ca.Function("grad", [z, p], [grad])
    q_expr = grad_fn(zero, p)
    A_expr = ca.jacobian(eq, z)
    C_expr = ca.jacobian(ineq, z)
    P_expr, A_expr, C_expr = _matrices_at_zero(z, p, P_expr, A_expr, C_expr, P_const)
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
    return QPData(n, P, A, C, P_var, data_fn, eval_fn, out_slices)


def symbol_for(fn: ca.Function, name: str = "p") -> ca.SX | ca.MX:
    """A symbol of the size of ``fn``'s input, of the kind ``fn`` can be called on (an MX
    function, such as a table product, takes no SX).

    Parameters
    ----------
    fn : casadi.Function
        A function of one input.
    name : str
        The symbol's name.

    Returns
    -------
    casadi.SX or casadi.MX
    """
    return (ca.MX if fn.is_a("MXFunction") else ca.SX).sym(name, fn.numel_in(0))


#: SX instructions above which affine QP data are evaluated as ``d0 + J p`` (about the size
#: whose straight-line C gcc compiles only at -O0 in acceptable time, codegen.py)
AFFINE_MIN_INSTRUCTIONS = 12_000


def _affine_evaluator(data_fn: ca.Function) -> ca.Function:
    """``data_fn``, or ``p -> d0 + J p`` (an MX function with numeric ``d0`` and sparse
    ``J``) when the data are affine in ``p`` and the straight-line code is large.

    The expanded function computes every entry with its own products: on large forms a sparse
    product with constant arrays compiles much faster and runs faster; on small forms the
    straight-line code is faster, hence the size limit (docs/performance.md, "Figures
    behind the code"). Non-affine data (the ℓ1 dual's ``1/λ_y``) keep the expanded code.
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
    # forward derivatives along the unit directions: the Jacobian of an affine map to
    # round-off, far faster than a symbolic Jacobian
    J = data_fn.forward(1).map(n)(np.zeros((n, n)), ca.repmat(d0, 1, n), np.eye(n))
    J = ca.sparsify(ca.DM(J))
    if J.nnz() >= n_instr:
        return data_fn
    p = ca.MX.sym("p", n)
    affine = ca.densify(ca.DM(d0) + ca.mtimes(J, p))
    return ca.Function(data_fn.name(), [p], [affine], ["p"], ["data"])


# ---------------------------------------------------------------------------- terms
# A term is one part of the DeePC problem. Its value in J(g, σ) is written once, here
# (``cost_fn``); its QP encoding is written once per form (deepc_casadi/forms). Constraint-only
# terms have ``cost_fn`` returning None (their feasibility is checked by checks.py).


def _blocks(spec: ProblemSpec) -> tuple[slice, slice]:
    """Where ``Uf g`` and ``Yf g`` lie in ``M g = [Up; Yp; Uf; Yf] g``."""
    k2 = (spec.m + spec.p) * spec.T_ini
    k3 = k2 + spec.m * spec.N
    return slice(k2, k3), slice(k3, k3 + spec.p * spec.N)


@dataclass(frozen=True, eq=False)
class Tracking:
    """``Σ_k ‖y_k - r_k‖²_Q + ‖u_k - u_r,k‖²_R`` over the horizon.

    Parameters
    ----------
    Q, R : ndarray
        Stage weights ``(p, p)`` and ``(m, m)``.
    """

    Q: np.ndarray
    R: np.ndarray
    name = "tracking"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """
        Qb, Rb = np.kron(np.eye(spec.N), self.Q), np.kron(np.eye(spec.N), self.R)
        s_uf, s_yf = _blocks(spec)

        def value(Mg, g, sigma, prm, sl):
            ey = Mg[s_yf] - prm[sl["y_ref"]]
            eu = Mg[s_uf] - prm[sl["u_ref"]]
            return ey @ (Qb @ ey) + eu @ (Rb @ eu)

        return value


def _projection(spec: ProblemSpec):
    B = row_space_basis(np.vstack([spec.Up, spec.Yp, spec.Uf]), spec.rank_rtol)

    def reg(g):
        h = g - B @ (B.T @ g)
        return h @ h

    return reg


#: ``reg_g`` -> (spec -> the regularizer's value ``g -> reg_g(g)``)
_G_REGULARIZERS = {
    "l1": lambda spec: lambda g: np.abs(g).sum(),
    "l2": lambda spec: lambda g: g @ g,
    "projection": _projection,
}


@dataclass(frozen=True)
class GRegularizer:
    """``λ_g reg_g(g)``: ``‖g‖₁`` (``"l1"``), ``‖g‖²`` (``"l2"``), ``‖(I - Π)g‖²``
    (``"projection"``, ``Π`` the projector onto the row space of ``[Up; Yp; Uf]``).

    Parameters
    ----------
    kind : {"l1", "l2", "projection"}
        The regularizer.
    """

    kind: str
    name = "reg_g"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """
        reg = _G_REGULARIZERS[self.kind](spec)

        def value(Mg, g, sigma, prm, sl):
            return prm[sl["lambda_g"]][0] * reg(g)

        return value


@dataclass(frozen=True)
class SlackRegularizer:
    """``λ_y reg_y(σ_y)`` (``‖σ‖₁`` or ``‖σ‖²``) with the past-window equalities
    ``Up g = u_ini``, ``Yp g = y_ini + σ_y``.

    Parameters
    ----------
    kind : {"l1", "l2"}
        The regularizer of the slack.
    """

    kind: str
    name = "reg_y"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """
        reg = {"l1": lambda s: np.abs(s).sum(), "l2": lambda s: s @ s}[self.kind]

        def value(Mg, g, sigma, prm, sl):
            return prm[sl["lambda_y"]][0] * reg(sigma)

        return value


@dataclass(frozen=True, eq=False)
class InputBounds:
    """``u_min <= u_k <= u_max`` at every step of the horizon (``±inf`` where absent).

    Parameters
    ----------
    lo, hi : ndarray
        Per-channel bounds.
    """

    lo: np.ndarray
    hi: np.ndarray
    name = "input_bounds"

    def cost_fn(self, spec: ProblemSpec):
        """None: a constraint adds nothing to ``J``.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        None
        """
        return None


@dataclass(frozen=True, eq=False)
class OutputBounds(InputBounds):
    """``y_min <= y_k <= y_max`` at every step of the horizon (``±inf`` where absent).

    Parameters
    ----------
    lo, hi : ndarray
        Per-channel bounds.
    """

    name = "output_bounds"


def _plan(spec: ProblemSpec, Mg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The planned inputs ``(N, m)`` and outputs ``(N, p)`` in ``M g``."""
    s_uf, s_yf = _blocks(spec)
    return Mg[s_uf].reshape(spec.N, spec.m), Mg[s_yf].reshape(spec.N, spec.p)


@dataclass(frozen=True, eq=False)
class RateWeight:
    """``Σ_k ‖u_k - u_{k-1}‖²_{R_delta}``, ``u_{-1}`` the last row of ``u_ini``.

    Parameters
    ----------
    R_delta : ndarray
        The weight ``(m, m)``.
    """

    R_delta: np.ndarray
    name = "R_delta"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """

        def value(Mg, g, sigma, prm, sl):
            u, _ = _plan(spec, Mg)
            du = np.diff(np.vstack([prm[sl["u_ini"]][-spec.m :], u]), axis=0)
            return float(np.einsum("ki,ij,kj->", du, self.R_delta, du))

        return value


@dataclass(frozen=True)
class SoftOutputBounds:
    """``λ_s Σ max(0, y - y_max, y_min - y)``: the soft output bounds at their best slack.

    Parameters
    ----------
    lambda_s : float
        The slacks' weight.
    """

    lambda_s: float
    name = "soft_output_bounds"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """
        s_yf = _blocks(spec)[1]

        def value(Mg, g, sigma, prm, sl):
            _, _, lo, hi = spec.plan_bounds(prm)
            y = Mg[s_yf]
            with np.errstate(invalid="ignore"):
                over = np.maximum(np.maximum(y - hi, lo - y), 0.0)
            return self.lambda_s * float(over.sum())

        return value


@dataclass(frozen=True)
class InputSlack:
    """``λ_u reg_u(σ_u)`` with ``Up g = u_ini + σ_u``.

    Parameters
    ----------
    lambda_u : float
        The slack's weight.
    kind : {"l1", "l2"}
        ``reg_u``.
    """

    lambda_u: float
    kind: str
    name = "reg_u"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """
        k1 = spec.m * spec.T_ini

        def value(Mg, g, sigma, prm, sl):
            s = Mg[:k1] - prm[sl["u_ini"]]
            return self.lambda_u * float(np.abs(s).sum() if self.kind == "l1" else s @ s)

        return value


@dataclass(frozen=True)
class ProjectionPenalty:
    """``λ_proj ‖(I - Π)g‖²``, the second regularizer.

    Parameters
    ----------
    lambda_proj : float
        Its weight.
    """

    lambda_proj: float
    name = "lambda_proj"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """
        reg = _projection(spec)
        return lambda Mg, g, sigma, prm, sl: self.lambda_proj * reg(g)


@dataclass(frozen=True, eq=False)
class ExtraCost:
    """The user's ``extra_cost(u, y, g)`` (:class:`deepc_casadi.general.ExtraTerms`).

    Parameters
    ----------
    extra : ExtraTerms
        The user terms.
    """

    extra: object
    name = "extra_cost"

    def cost_fn(self, spec: ProblemSpec):
        """``(Mg, g, σ, p, slices) -> value`` of this term.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        callable
        """
        s_uf, s_yf = _blocks(spec)

        def value(Mg, g, sigma, prm, sl):
            pe = prm[sl["extra"]] if "extra" in sl else np.zeros(0)
            return self.extra.cost_value(np.concatenate([Mg[s_uf], Mg[s_yf], g]), pe)

        return value


@dataclass(frozen=True)
class Constraint:
    """A constraint-only term of the general problem (``hard_window``, ``rate_limits``,
    ``terminal``, ``extra_constraints``): checked by :mod:`deepc_casadi.checks`.

    Parameters
    ----------
    name : str
        Which one.
    """

    name: str

    def cost_fn(self, spec: ProblemSpec):
        """None: a constraint adds nothing to ``J``.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        None
        """
        return None


class DeePCCost:
    """``J(g, σ_y)`` of the problem (docs/problem.md), constants included, no factor ½.

    The sum of the terms' values (:meth:`ProblemSpec.terms`), in their order.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.
    """

    def __init__(self, spec: ProblemSpec) -> None:
        self._parts = [(t.name, f) for t in spec.terms() if (f := t.cost_fn(spec)) is not None]

    def __call__(self, Mg, g, sigma, prm, sl) -> float:
        """``J`` from ``Mg = [Up; Yp; Uf; Yf] g``, ``g``, ``σ`` and the parameters.

        Parameters
        ----------
        Mg, g, sigma : ndarray
            The products, the combination and the slack (time-major).
        prm : ndarray
            The parameter vector; ``sl`` its slices (:meth:`ProblemSpec.param_slices`).
        sl : dict
            Parameter slices.

        Returns
        -------
        float
            NaN when the products are not finite.
        """
        if not np.isfinite(Mg).all():
            return np.nan
        # a diverged answer (|x| ~ 1e200) overflows to inf, which the checks reject
        with np.errstate(over="ignore", invalid="ignore"):
            it = iter(self._parts)
            total = next(it)[1](Mg, g, sigma, prm, sl)
            for _, f in it:
                total = total + f(Mg, g, sigma, prm, sl)
            return float(total)

    def parts(self, Mg, g, sigma, prm, sl) -> dict[str, float]:
        """Each term's value, by term name (same arguments as calling the object).

        Parameters
        ----------
        Mg, g, sigma, prm : ndarray
            As for ``__call__``.
        sl : dict
            Parameter slices.

        Returns
        -------
        dict of str to float
        """
        return {nm: float(f(Mg, g, sigma, prm, sl)) for nm, f in self._parts}
