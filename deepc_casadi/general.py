"""The general DeePC problem's terms (docs/problem.md): the user's CasADi terms, the primal
QP writer shared by the primal forms, and the checks of the new constraints.

* :class:`ExtraTerms` reads ``extra_cost(u, y, g)`` and ``extra_constraints(u, y, g)``,
  refuses what is not a convex quadratic cost or affine constraints, and keeps them as
  CasADi functions of ``x = [vec(u); vec(y); g]`` (time-major) and their parameters.
* :func:`write_primal` writes every term of a :class:`~deepc_casadi.problem.ProblemSpec` for
  a primal form whose combination is ``g = G c`` (``c`` the form's core variables): each term
  is written here once, and the forms differ only in ``G`` and in their regularizer.
* :class:`TermChecker` verifies the rate limits, the terminal equalities and the user's
  constraints of one answer (the checks of :mod:`deepc_casadi.checks` call it).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .hankel import hankel
from .problem import ProblemSpec, QPData, qp_data, row_space_basis

__all__ = ["ExtraTerms", "write_primal", "TermChecker", "recover_primal", "build_spec"]

INF = np.inf


def _call(fn, args, name: str):
    try:
        return fn(*args)
    except Exception as exc:  # the user's code: its error, named
        raise ValueError(f"{name} failed on the CasADi symbols (u, y, g): {exc}") from exc


def _as_sx(v, name: str) -> ca.SX:
    try:
        return ca.SX(v)
    except Exception as exc:
        raise TypeError(
            f"{name} must return CasADi expressions of the symbols it is given (SX), got "
            f"{type(v).__name__}"
        ) from exc


class ExtraTerms:
    """The user's cost and constraints, checked and extracted symbolically.

    Parameters
    ----------
    cost : callable or None
        ``cost(u, y, g[, params]) -> scalar``, a convex quadratic of ``(u, y, g)``.
    constraints : callable or None
        ``constraints(u, y, g[, params]) -> list of expressions e``, each affine in
        ``(u, y, g)``; the constraint is ``e <= 0``.
    params : dict of str to array_like, optional
        Names and default values of the parameters (``solve(..., params=...)`` overrides
        them per call); with params the callables get a fourth argument, a dict of symbols.
    N, m, p, Nc : int
        Horizon, channels and the length of ``g``.

    Raises
    ------
    ValueError
        A non-scalar or non-quadratic or non-convex cost, a non-affine constraint, a Hessian
        or constraint matrix that depends on the parameters (naming the term).
    TypeError
        A callable that returns something other than CasADi expressions.
    """

    def __init__(self, cost, constraints, params, N: int, m: int, p: int, Nc: int) -> None:
        self.shapes: dict[str, tuple] = {}
        defaults = []
        for nm, v in (params or {}).items():
            a = np.asarray(v, dtype=float)
            self.shapes[nm] = a.shape
            defaults.append(a.ravel())
        self.defaults = np.concatenate(defaults) if defaults else np.zeros(0)
        self.n_params = self.defaults.size
        u = ca.SX.sym("u", N, m)
        y = ca.SX.sym("y", N, p)
        g = ca.SX.sym("g", Nc)
        self._ps = ca.SX.sym("params", self.n_params)
        args = (u, y, g) + ((self.symbols(self._ps),) if params else ())
        self._x = ca.vertcat(ca.vec(u.T), ca.vec(y.T), g)
        self._g = g
        c = ca.SX(0.0)
        self.has_cost = cost is not None
        if cost is not None:
            c = _as_sx(_call(cost, args, "extra_cost"), "extra_cost")
            if c.shape != (1, 1):
                raise ValueError(f"extra_cost must return a scalar, got shape {c.shape}")
            self._check_quadratic(c)
        e = ca.SX(0, 1)
        if constraints is not None:
            out = _call(constraints, args, "extra_constraints")
            rows = list(out) if isinstance(out, (list, tuple)) else [out]
            e = ca.vertcat(*[ca.vec(_as_sx(r, "extra_constraints")) for r in rows])
            self._check_affine(e)
        self.n_cons = e.numel()
        self.cost_fn = ca.Function("extra_cost", [self._x, self._ps], [c])
        self.cons_fn = ca.Function("extra_constraints", [self._x, self._ps], [e])
        both = ca.vertcat(c, e)
        #: whether a term reads g itself (the row-space reduction cannot carry it then)
        self.reads_g = bool(ca.depends_on(both, g))
        J = ca.Function("J", [self._ps], [ca.jacobian(e, self._x)])(self.defaults)
        self._J_abs = np.abs(np.asarray(ca.DM(J)))

    def symbols(self, vec):
        """The parameters as a dict of symbols of their shapes, read from ``vec``.

        Parameters
        ----------
        vec : casadi.SX or casadi.MX
            The flat parameter block (row-major per parameter).

        Returns
        -------
        dict
        """
        out, k = {}, 0
        for nm, shp in self.shapes.items():
            n = int(np.prod(shp))
            part = vec[k : k + n]
            out[nm] = part.reshape((shp[1], shp[0])).T if len(shp) == 2 else part
            k += n
        return out

    def _samples(self, rng):
        nx = self._x.numel()
        for s in (1.0, 0.1, 3.0):
            yield rng.normal(size=nx) * s, self.defaults + rng.normal(size=self.n_params) * s

    def _check_quadratic(self, c: ca.SX) -> None:
        x, ps = self._x, self._ps
        H, grad = ca.hessian(c, x)
        bad = not ca.is_quadratic(c, x) or ca.depends_on(H, ps) or ca.depends_on(H, x)
        f = ca.Function("f", [x, ps], [c, grad, H])
        rng = np.random.default_rng(0)
        for xs, pv in () if bad else self._samples(rng):
            c0, g0, H0 = (np.asarray(v) for v in f(np.zeros(x.numel()), pv))
            cx = float(f(xs, pv)[0])
            model = float(c0.item() + g0.ravel() @ xs + 0.5 * xs @ H0 @ xs)
            if abs(cx - model) > 1e-8 * (1.0 + abs(cx) + abs(model)):
                bad = True
        if bad:
            raise ValueError(
                "extra_cost must be a quadratic of (u, y, g) whose Hessian does not depend on "
                "the parameters (e.g. sumsq, bilinear forms, linear terms); got another function"
            )
        Hn = np.asarray(f(np.zeros(x.numel()), self.defaults)[2])
        Hn = 0.5 * (Hn + Hn.T)
        ev = np.linalg.eigvalsh(Hn) if Hn.size else np.zeros(1)
        if ev.min() < -1e-9 * max(1.0, np.abs(ev).max()):
            raise ValueError(
                f"extra_cost must be convex: its Hessian has the eigenvalue {ev.min():.3g} < 0"
            )

    def _check_affine(self, e: ca.SX) -> None:
        x, ps = self._x, self._ps
        J = ca.jacobian(e, x)
        f = ca.Function("e", [x, ps], [e, J])
        for k in range(e.numel()):
            row = e[k]
            bad = not ca.is_linear(row, x) or ca.depends_on(J[k, :], x)
            if not bad and ca.depends_on(J[k, :], ps):
                raise ValueError(
                    f"extra_constraints: row {k} has coefficients of (u, y, g) that depend on "
                    "the parameters; only its constant part may"
                )
            rng = np.random.default_rng(k)
            for xs, pv in () if bad else self._samples(rng):
                e0, J0 = (np.asarray(v) for v in f(np.zeros(x.numel()), pv))
                ex = np.asarray(f(xs, pv)[0]).ravel()
                model = e0.ravel() + J0 @ xs
                if abs(ex[k] - model[k]) > 1e-8 * (1.0 + abs(ex[k]) + abs(model[k])):
                    bad = True
            if bad:
                raise ValueError(
                    f"extra_constraints: row {k} is not affine in (u, y, g); each constraint "
                    "must be an affine expression e with e <= 0"
                )

    def cost_value(self, x: np.ndarray, pe: np.ndarray) -> float:
        """The cost at ``x = [vec(u); vec(y); g]`` and the parameters ``pe``.

        Parameters
        ----------
        x, pe : ndarray
            The point and the parameter block.

        Returns
        -------
        float
        """
        return float(self.cost_fn(x, pe)) if self.has_cost else 0.0

    def violation(self, x: np.ndarray, pe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``e(x)`` and the scale each row is checked to (``|J||x| + |e - Jx|``).

        Parameters
        ----------
        x, pe : ndarray
            The point and the parameter block.

        Returns
        -------
        e, scale : ndarray
        """
        e = np.asarray(self.cons_fn(x, pe)).ravel()
        Jx = self._J_abs @ np.abs(x)
        return e, np.maximum(Jx + np.abs(e), 1e-12)


def _bound_expr(const: np.ndarray, par, idx: np.ndarray, every: bool) -> ca.MX:
    """The bounds ``const[idx]`` as rows: the parameter entries where finite (per-call
    bounds; all of them with ``every``, where a default may be ``±inf``), ``±inf``
    constants where the side is absent."""
    c = const[idx]
    fin = np.arange(c.size) if every else np.flatnonzero(np.isfinite(c))
    base = np.where(np.isfinite(c) | every, 0.0, c)
    if par is None or not fin.size:
        return ca.MX(ca.DM(c))
    E = ca.DM(ca.Sparsity.triplet(c.size, fin.size, fin.tolist(), list(range(fin.size))), 1.0)
    return ca.DM(base) + ca.mtimes(E, par[idx[fin].tolist()])


class _Rows:
    """Variables, cost, equality and inequality rows of a primal QP being written."""

    def __init__(self) -> None:
        self.z: list[tuple[str, ca.MX]] = []
        self.f = 0
        self.quad: list = []  # (variable name, Hessian block) of the numeric quadratics
        self.eq: list = []
        self.rows: list = []
        self.lo: list = []
        self.hi: list = []

    def var(self, name: str, n: int, nonneg: bool = False) -> ca.MX:
        v = ca.MX.sym(name, n)
        self.z.append((name, v))
        if nonneg:
            self.ineq(v, ca.DM.zeros(n), ca.DM.inf(n))
        return v

    def ineq(self, row, lo, hi) -> None:
        self.rows.append(row)
        self.lo.append(lo)
        self.hi.append(hi)

    def slack(self, name: str, n: int, kind: str) -> tuple[ca.MX, ca.MX]:
        """``(σ, reg(σ))`` of an ℓ1 (``σ = s⁺ - s⁻``) or ℓ2 slack."""
        if kind == "l1":
            sp_, sm_ = self.var(f"{name}_plus", n), self.var(f"{name}_minus", n)
            self.ineq(ca.vertcat(sp_, sm_), ca.DM.zeros(2 * n), ca.DM.inf(2 * n))
            return sp_ - sm_, ca.sum1(sp_ + sm_)
        s = self.var(name, n)
        return s, ca.dot(s, s)


def _window(spec: ProblemSpec, par, rows: _Rows, c, UpG: np.ndarray, YpG: np.ndarray) -> None:
    """The past window: ``Up g = u_ini (+ σ_u)``, ``Yp g = y_ini (+ σ_y)`` and the slacks'
    costs. The σ_y slack is named as in the row-space form (``sigma`` or ``s_plus/s_minus``).
    The hard rows are kept independent (:func:`_independent_rows`)."""
    up, yp = ca.mtimes(ca.DM(UpG), c), ca.mtimes(ca.DM(YpG), c)
    hard_E, hard_b = [], []
    if spec.hard_window:
        hard_E.append(YpG)
        hard_b.append(par["y_ini"])
    else:
        sig, reg = rows.slack("s" if spec.reg_y == "l1" else "sigma", yp.numel(), spec.reg_y)
        rows.eq.append(yp - sig - par["y_ini"])
        rows.f += par["lambda_y"] * reg
    if spec.lambda_u is None:
        hard_E.insert(0, UpG)
        hard_b.insert(0, par["u_ini"])
    else:
        sig, reg = rows.slack("sigma_u", up.numel(), spec.reg_u)
        rows.eq.append(up - sig - par["u_ini"])
        rows.f += spec.lambda_u * reg
    if hard_E:
        rows.eq.insert(0, _independent_rows(np.vstack(hard_E), ca.vertcat(*hard_b), c, spec))


def _independent_rows(E: np.ndarray, b, c, spec: ProblemSpec) -> ca.MX:
    """``E c = b`` as rows: themselves when independent, else ``Uᵣᵀ D (E c - b)`` on the
    rank-``r`` left singular vectors of ``D E`` (``D`` scales the rows to unit norm).

    Exact data make the hard past window's rows dependent, which active-set solvers report as
    infeasible; the reduced rows have the same solutions whenever ``b`` is in the range of
    ``E``, and when it is not, the window check (``Up g = u_ini``, ``Yp g = y_ini`` per row)
    refuses the answer."""
    nr = np.linalg.norm(E, axis=1)
    D = 1.0 / np.where(nr > 0, nr, 1.0)
    U, sv, _ = np.linalg.svd(D[:, None] * E, full_matrices=False)
    r = int(np.sum(sv > spec.rank_rtol * sv[0])) if sv.size else 0
    if r == E.shape[0]:
        return ca.mtimes(ca.DM(E), c) - b
    T = U[:, :r].T * D
    return ca.mtimes(ca.DM(T @ E), c) - ca.mtimes(ca.DM(T), b)


def _weighted(rows: _Rows, v: tuple, X: np.ndarray, W: np.ndarray, o) -> ca.MX:
    """``‖X v - o‖²_W`` of the variable ``v = (name, symbol)``: its Hessian ``2XᵀWX`` goes
    to ``rows.quad`` (numeric: a symbolic Hessian of the products is slow on large forms,
    docs/performance.md), the rest is returned."""
    H = X.T @ W @ X
    rows.quad.append((v[0], H + H.T))
    return -2.0 * ca.dot(ca.mtimes(ca.DM((W @ X).T), o), v[1]) + ca.bilin(ca.DM(W), o, o)


def _plan_terms(spec: ProblemSpec, par, rows: _Rows, u, y, v_u: tuple, X_u) -> None:
    """Bounds (hard or soft, per-call where they are parameters), rates, terminal steps."""
    N, m, p = spec.N, spec.m, spec.p
    u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
    bp = spec.bound_params
    for v, lo, hi, nl, nh, soft in (
        (u, u_lo, u_hi, "u_lo", "u_hi", False),
        (y, y_lo, y_hi, "y_lo", "y_hi", spec.y_bounds == "soft"),
    ):
        every = spec.per_call_bounds  # rows on every side: any bound may come per call
        idx = np.flatnonzero(np.isfinite(lo) | np.isfinite(hi) | every)
        if not idx.size:
            continue
        lo_e = _bound_expr(lo, par[nl] if bp else None, idx, every)
        hi_e = _bound_expr(hi, par[nh] if bp else None, idx, every)
        sel = v[idx.tolist()]
        if not soft:
            rows.ineq(sel, lo_e, hi_e)
            continue
        s = rows.var("s_bounds", idx.size, nonneg=True)
        rows.f += spec.lambda_s * ca.sum1(s)
        rows.ineq(sel + s, lo_e, ca.DM.inf(idx.size))
        rows.ineq(sel - s, -ca.DM.inf(idx.size), hi_e)
    du = u - ca.vertcat(par["u_ini"][-m:], u[:-m] if N > 1 else ca.MX(0, 1))
    if spec.R_delta is not None and np.any(spec.R_delta):
        D = np.eye(N * m) - np.eye(N * m, k=-m)  # Δu = D u - [u_{-1}; 0]
        prev = ca.vertcat(par["u_ini"][-m:], ca.DM.zeros((N - 1) * m))
        rows.f += _weighted(rows, v_u, D @ X_u, np.kron(np.eye(N), spec.R_delta), prev)
    if spec.du_min is not None:
        lo, hi = np.tile(spec.du_min, N), np.tile(spec.du_max, N)
        idx = np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))
        if idx.size:
            rows.ineq(du[idx.tolist()], ca.DM(lo[idx]), ca.DM(hi[idx]))
    k = spec.terminal_steps
    if k:
        rows.eq.append(y[(N - k) * p :] - par["y_ref"][(N - k) * p :])
        rows.eq.append(u[(N - k) * m :] - par["u_ref"][(N - k) * m :])


def write_primal(
    spec: ProblemSpec, p, par, c: ca.MX, G: np.ndarray, reg, core_nonneg: bool, lift=False
):
    """Write every term of ``spec`` for a primal form with ``g = G c`` and extract the QP.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.
    p, par : casadi.MX, dict
        The parameter vector and its parts (:func:`~deepc_casadi.problem.sym_params`).
    c : casadi.MX
        The form's core variables (first in ``z``).
    G : ndarray, shape (Nc, len(c))
        ``g = G c``.
    reg : casadi.MX
        The form's ``λ_g reg_g(g)`` as an expression of ``c``.
    core_nonneg : bool
        Add the rows ``c >= 0`` (the split ``g = g⁺ - g⁻``).
    lift : bool
        The plans as variables ``u``, ``y`` with the rows ``u = Uf G c``, ``y = Yf G c``:
        a sparse Hessian instead of the dense ``(Yf G)ᵀ Q (Yf G)`` (large ``c``).

    Returns
    -------
    data : QPData
    z_slices : dict of str to slice
    """
    N = spec.N
    Mb = [X @ G for X in (spec.Up, spec.Yp, spec.Uf, spec.Yf)]
    rows = _Rows()
    rows.z.append(("core", c))
    rows.f = reg
    if lift:
        v_u, v_y = (
            ("u_plan", rows.var("u_plan", spec.m * N)),
            ("y_plan", rows.var("y_plan", spec.p * N)),
        )
        rows.eq += [v_u[1] - ca.mtimes(ca.DM(Mb[2]), c), v_y[1] - ca.mtimes(ca.DM(Mb[3]), c)]
        X_u, X_y = np.eye(spec.m * N), np.eye(spec.p * N)
    else:
        v_u = v_y = ("core", c)
        X_u, X_y = Mb[2], Mb[3]
    u, y = ca.mtimes(ca.DM(X_u), v_u[1]), ca.mtimes(ca.DM(X_y), v_y[1])
    Qb, Rb = np.kron(np.eye(N), spec.Q), np.kron(np.eye(N), spec.R)
    rows.f += _weighted(rows, v_y, X_y, Qb, par["y_ref"])
    rows.f += _weighted(rows, v_u, X_u, Rb, par["u_ref"])
    _window(spec, par, rows, c, Mb[0], Mb[1])
    _plan_terms(spec, par, rows, u, y, v_u, X_u)
    if spec.lambda_proj > 0:
        B = row_space_basis(np.vstack([spec.Up, spec.Yp, spec.Uf]), spec.rank_rtol)
        RG = G - B @ (B.T @ G)
        W = RG.T @ RG
        rows.quad.append(("core", spec.lambda_proj * (W + W.T)))
    if spec.extra is not None:
        x = ca.vertcat(u, y, ca.mtimes(ca.DM(G), c))
        pe = par["extra"] if "extra" in par else ca.MX(0, 1)
        if spec.extra.has_cost:
            rows.f += spec.extra.cost_fn(x, pe)
        if spec.extra.n_cons:
            n = spec.extra.n_cons
            rows.ineq(spec.extra.cons_fn(x, pe), -ca.DM.inf(n), ca.DM.zeros(n))
    if core_nonneg:
        rows.ineq(c, ca.DM.zeros(c.numel()), ca.DM.inf(c.numel()))
    z_slices, k = {}, 0
    for nm, v in rows.z:
        z_slices[nm] = slice(k, k + v.numel())
        k += v.numel()
    z = ca.vertcat(*[v for _, v in rows.z])
    eq = ca.vertcat(*rows.eq) if rows.eq else ca.MX(0, 1)
    ineq = ca.vertcat(*rows.rows) if rows.rows else ca.MX(0, 1)
    lo = ca.vertcat(*rows.lo) if rows.lo else ca.DM(0, 1)
    hi = ca.vertcat(*rows.hi) if rows.hi else ca.DM(0, 1)
    P = np.zeros((k, k)) if rows.quad else None
    for nm, H in rows.quad:
        P[z_slices[nm], z_slices[nm]] += H
    data: QPData = qp_data(spec, z, p, rows.f, eq, ineq, lo, hi, P)
    return data, z_slices


def recover_primal(form, x: np.ndarray, params, sl):
    """``(M g, g, σ_y)`` of a primal form written by :func:`write_primal` (``form.extra``
    holds ``G`` and ``MG = M G``; ``σ_y = 0`` with a hard past window).

    Parameters
    ----------
    form : QPForm
        The form.
    x : ndarray
        The primal solution.
    params : ndarray
        The parameters.
    sl : dict
        Their slices.

    Returns
    -------
    Mg, g, sigma : ndarray
    """
    zs = form.z_slices
    c = x[zs["core"]]
    g = form.extra["G"] @ c
    Mg = form.extra["MG"] @ c
    if "sigma" in zs:
        sigma = x[zs["sigma"]]
    elif "s_plus" in zs:
        sigma = x[zs["s_plus"]] - x[zs["s_minus"]]
    else:
        sigma = np.zeros(form.spec.p * form.spec.T_ini)
    return Mg, g, sigma


class TermChecker:
    """The checks of the general terms' constraints on one answer.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.
    u_sc, y_sc : ndarray
        Per-channel data scales.
    """

    def __init__(self, spec: ProblemSpec, u_sc: np.ndarray, y_sc: np.ndarray) -> None:
        self.spec = spec
        N, m, p = spec.N, spec.m, spec.p
        s = (m + p) * spec.T_ini
        self.s_uf = slice(s, s + m * N)
        self.s_yf = slice(s + m * N, s + (m + p) * N)
        self.u_sc, self.y_sc = np.tile(u_sc, N), np.tile(y_sc, N)
        self.rate = spec.du_min is not None and (
            np.isfinite(spec.du_min).any() or np.isfinite(spec.du_max).any()
        )
        if self.rate:
            self.du_lo, self.du_hi = np.tile(spec.du_min, N), np.tile(spec.du_max, N)
            lim = [np.where(np.isfinite(v), np.abs(v), 0.0) for v in (self.du_lo, self.du_hi)]
            self.du_scale = np.maximum(self.u_sc, np.maximum(*lim))

    def check(self, Mg: np.ndarray, g: np.ndarray, prm: np.ndarray, sl: dict, tol: float, info):
        """``""`` when the rate limits, terminal equalities and user constraints hold to
        ``tol`` (each in its own scale), else the status text.

        Parameters
        ----------
        Mg, g : ndarray
            The answer's products and combination.
        prm : ndarray
            The parameters; ``sl`` their slices.
        sl : dict
            Parameter slices.
        tol : float
            ``check_tol``.
        info : dict
            Receives ``term_violation``.

        Returns
        -------
        str
        """
        spec, m, p, N = self.spec, self.spec.m, self.spec.p, self.spec.N
        u, y = Mg[self.s_uf], Mg[self.s_yf]
        worst, reason = 0.0, ""
        if self.rate:
            du = u - np.concatenate([prm[sl["u_ini"]][-m:], u[:-m]])
            with np.errstate(invalid="ignore"):
                over = np.maximum(self.du_lo - du, du - self.du_hi) / self.du_scale
            k = int(np.argmax(over))
            worst = max(worst, over[k])
            if over[k] > tol:
                reason = f"inaccurate: input-rate limit violated by {over[k]:.2e} (relative)"
        k = spec.terminal_steps
        if k and not reason:
            ey = np.abs(y - prm[sl["y_ref"]])[(N - k) * p :] / self.y_sc[(N - k) * p :]
            eu = np.abs(u - prm[sl["u_ref"]])[(N - k) * m :] / self.u_sc[(N - k) * m :]
            v = max(ey.max(initial=0.0), eu.max(initial=0.0))
            worst = max(worst, v)
            if v > tol:
                reason = f"inaccurate: terminal equality residual {v:.2e} (relative)"
        if spec.extra is not None and spec.extra.n_cons and not reason:
            pe = prm[sl["extra"]] if "extra" in sl else np.zeros(0)
            e, sc = spec.extra.violation(np.concatenate([u, y, g]), pe)
            v = float(np.max(e / sc))
            worst = max(worst, v)
            if v > tol:
                reason = f"inaccurate: extra_constraints violated by {v:.2e} (relative)"
        info["term_violation"] = float(worst)
        return reason


def build_spec(blocks, sizes, weights, reg_g: str, reg_y: str, bounds, lambda_y, terms: dict):
    """The :class:`~deepc_casadi.problem.ProblemSpec` of a controller's arguments (checked
    by :func:`deepc_casadi.validation.check_deepc_args`; this reads their shapes).

    Parameters
    ----------
    blocks : tuple of ndarray
        The data ``(u, y)``, ``(T, m)`` and ``(T, p)``: the Hankel blocks are built from
        them (depth ``T_ini + N``, split into past and future rows).
    sizes : tuple of int
        ``(m, p, T_ini, N)``.
    weights : tuple
        ``(Q, R)`` as given.
    reg_g, reg_y : str
        The regularizers.
    bounds : tuple
        ``(u_min, u_max, y_min, y_max)`` as given.
    lambda_y : float or None
        None: a hard past window.
    terms : dict
        The general terms (:data:`deepc_casadi.validation.TERM_DEFAULTS`).

    Returns
    -------
    ProblemSpec

    Raises
    ------
    ValueError, TypeError
        From the user terms (:class:`ExtraTerms`) or a shape.
    """
    from . import validation as v

    m, p, Ti, N = sizes
    Hu, Hy = hankel(blocks[0], Ti + N), hankel(blocks[1], Ti + N)
    Up, Yp, Uf, Yf = Hu[: m * Ti], Hy[: p * Ti], Hu[m * Ti :], Hy[p * Ti :]
    t = {**v.TERM_DEFAULTS, **terms}
    bv = v.bound_vector
    lo_u, hi_u, lo_y, hi_y = bounds
    extra = None
    if t["extra_cost"] is not None or t["extra_constraints"] is not None:
        extra = ExtraTerms(
            t["extra_cost"], t["extra_constraints"], t["params"], N, m, p, Up.shape[1]
        )
    elif t["params"]:
        raise ValueError("params are the parameters of extra_cost/extra_constraints: give one")
    rate = t["du_min"] is not None or t["du_max"] is not None
    return ProblemSpec(
        Up=Up,
        Yp=Yp,
        Uf=Uf,
        Yf=Yf,
        m=m,
        p=p,
        T_ini=Ti,
        N=N,
        Q=v.weight_matrix(weights[0], p, "Q"),
        R=v.weight_matrix(weights[1], m, "R"),
        reg_g=reg_g,
        reg_y=reg_y,
        u_min=bv(lo_u, m, "u_min", -1),
        u_max=bv(hi_u, m, "u_max", +1),
        y_min=bv(lo_y, p, "y_min", -1),
        y_max=bv(hi_y, p, "y_max", +1),
        R_delta=None if t["R_delta"] is None else v.weight_matrix(t["R_delta"], m, "R_delta"),
        du_min=bv(t["du_min"], m, "du_min", -1) if rate else None,
        du_max=bv(t["du_max"], m, "du_max", +1) if rate else None,
        y_bounds=t["y_bounds"],
        lambda_s=float(t["lambda_s"]),
        lambda_u=None if t["lambda_u"] is None else float(t["lambda_u"]),
        reg_u=t["reg_u"],
        hard_window=lambda_y is None,
        lambda_proj=float(t["lambda_proj"]),
        terminal_steps=int(t["terminal_steps"]),
        per_call_bounds=bool(t["per_call_bounds"]),
        extra=extra,
    )
