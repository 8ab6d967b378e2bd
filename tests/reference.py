"""Independent reference formulations for the deepc-casadi tests.

Nothing here imports ``deepc_casadi``: every quantity is recomputed from the definitions of
``shared/DESIGN.md`` §3 (conventions) and §4 (the DeePC problem), with plain loops where the
library is vectorised, and with cvxpy + Clarabel (tight tolerances) as the optimiser.

Contents
--------
* :func:`block_hankel` -- time-major block Hankel matrix, written with explicit loops.
* :func:`projection_matrix` -- ``Pi = pinv(Phi) Phi`` by an SVD with an explicit rank tolerance.
* :func:`reference_deepc` -- the DeePC problem of DESIGN.md §4 solved by cvxpy/Clarabel.
* :func:`deepc_cost` -- J(g, sigma_y) of DESIGN.md §4 evaluated in numpy (from Uf, Yf).
* :func:`evaluate_deepc` -- J and the constraint residuals at any given g (from the data).
* :func:`kkt_certificate` -- KKT optimality certificate of the problem in numpy form.
* :func:`mpc_reference` -- the model-based (condensed) MPC plan from the true state (with an
  optional input-rate weight and rate limits).
* :func:`reference_general` -- the general problem of issue 21 (every term of
  docs/problem.md: rate weight and limits, soft output bounds, u_ini slack, hard past window,
  the second regulariser, terminal steps, time-varying bounds, extra cost/constraints as
  matrices), cvxpy + the certified polish; :func:`general_cost` its J in numpy.
* :func:`state_from_window` -- the true state after an online window, by least squares.
* :func:`random_system`, :func:`random_data`, :func:`window_from_sim` -- test data.

Solver tolerances (Clarabel, see :data:`CLARABEL_OPTIONS`): ``tol_gap_abs = tol_gap_rel =
tol_feas = 1e-10``, ``tol_ktratio = 1e-8``, ``max_iter = 500``.

Clarabel alone is *not* reliable on the l1 problems: with these (and the default) tolerances
it often stops at "AlmostSolved" (cvxpy ``optimal_inaccurate``), and it has been seen there
0.5-0.7 % above the true optimum on l1/l1 problems with bounds. Hence, by default
(``polish=True``), every solver point is refined by an exact active-set method on the same
problem written in numpy, and accepted with a KKT certificate (:func:`kkt_certificate`:
primal feasibility, stationarity with bounded l1 subgradients and nonnegative inequality
multipliers, all to 1e-9 relative). If Clarabel's point cannot be certified, Clarabel without
dynamic regularisation and then PROXQP (:data:`PROXQP_OPTIONS`) provide other starting
points; for problems without l1 terms and bounds the exact equality-constrained least-squares
solution is used if the solver fails (Clarabel reports "infeasible" for lambda_g = 1e-8 on
noise-free data). A result is returned only if it is certified, or (uncertified) if cvxpy
reported ``"optimal"``; otherwise ``RuntimeError``. With ``polish=False`` only cvxpy's ``"optimal"``
is accepted.

Rank tolerance for the projection regulariser (and every rank decision in this module):
a singular value ``s_i`` counts when ``s_i > max(shape) * eps * s_max`` (``eps`` = float64
machine epsilon), the default of ``numpy.linalg.matrix_rank``.
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

__all__ = [
    "CLARABEL_OPTIONS",
    "block_hankel",
    "rank_tolerance",
    "numerical_rank",
    "projection_matrix",
    "PROXQP_OPTIONS",
    "COST_AGREEMENT_RTOL",
    "deepc_cost",
    "evaluate_deepc",
    "kkt_certificate",
    "reference_deepc",
    "mpc_reference",
    "condensed_prediction",
    "observability_matrix",
    "observability_index",
    "state_from_window",
    "random_system",
    "random_data",
    "window_from_sim",
    "general_cost",
    "reference_general",
]

#: Clarabel settings used by every cvxpy solve of this module.
CLARABEL_OPTIONS = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
    "tol_ktratio": 1e-8,
    "max_iter": 500,
}

#: PROXQP settings of the second-opinion solve (used only with ``polish=True``).
PROXQP_OPTIONS = {"eps_abs": 1e-9, "eps_rel": 0.0, "max_iter": 20_000}

#: Relative agreement required between J recomputed in numpy and cvxpy's reported value.
COST_AGREEMENT_RTOL = 1e-6


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------


def _as_signal(w, name: str) -> np.ndarray:
    """(T,) or (T, c) -> float (T, c)."""
    a = np.asarray(w, dtype=float)
    if a.ndim == 1:
        a = a.reshape(-1, 1)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a (time, channels) array, got shape {a.shape}")
    return a


def _weight(W, dim: int, name: str) -> np.ndarray:
    """Scalar or (dim, dim) weight -> symmetric PSD (dim, dim) matrix."""
    a = np.asarray(W, dtype=float)
    if a.ndim == 0:
        if a < 0:
            raise ValueError(f"{name} must be >= 0, got {float(a)}")
        return float(a) * np.eye(dim)
    if a.shape != (dim, dim):
        raise ValueError(f"{name} must be a scalar or ({dim}, {dim}), got shape {a.shape}")
    if not np.allclose(a, a.T, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(a).max())):
        raise ValueError(f"{name} must be symmetric")
    a = 0.5 * (a + a.T)
    if np.linalg.eigvalsh(a).min() < -1e-12 * max(1.0, np.abs(a).max()):
        raise ValueError(f"{name} must be positive semidefinite")
    return a


def _sqrt_factor(W: np.ndarray) -> np.ndarray:
    """F with F.T @ F = W for a symmetric PSD W (eigendecomposition, clips tiny negatives)."""
    w, V = np.linalg.eigh(W)
    w = np.clip(w, 0.0, None)
    return np.sqrt(w)[:, None] * V.T


def _trajectory(r, N: int, c: int, name: str, default_zero: bool = False) -> np.ndarray:
    """None (-> 0 if allowed), (c,) or (N, c) -> (N, c)."""
    if r is None:
        if default_zero:
            return np.zeros((N, c))
        raise ValueError(f"{name} is required")
    a = np.asarray(r, dtype=float)
    if a.ndim == 0 and c == 1:
        a = a.reshape(1)
    if a.shape == (c,):
        return np.tile(a, (N, 1))
    if a.shape == (N, c):
        return a.copy()
    if c == 1 and a.shape == (N,):
        return a.reshape(N, 1)
    raise ValueError(f"{name} must have shape ({c},) or ({N}, {c}), got {a.shape}")


def _window(w, T: int, c: int, name: str) -> np.ndarray:
    """(T, c), or (T*c,) already time-major vectorised (or (T,) when c == 1) -> (T, c)."""
    a = np.asarray(w, dtype=float)
    if a.shape == (T, c):
        return a.copy()
    if a.shape == (T * c,):
        return a.reshape(T, c)
    raise ValueError(f"{name} must have shape ({T}, {c}), got {a.shape}")


def _bound(b, c: int, name: str, sign: float) -> np.ndarray | None:
    """None, scalar or (c,) -> (c,) with +-inf for missing entries, or None."""
    if b is None:
        return None
    a = np.asarray(b, dtype=float)
    if a.ndim == 0:
        a = np.full(c, float(a))
    if a.shape != (c,):
        raise ValueError(f"{name} must be a scalar or have shape ({c},), got {a.shape}")
    a = np.where(np.isnan(a), sign * np.inf, a)
    return a


def _check_bounds(lo, hi, name: str) -> None:
    if lo is not None and hi is not None and np.any(lo > hi):
        raise ValueError(f"{name}_min > {name}_max: {lo} > {hi}")


def _box_constraints(expr_rows: np.ndarray, x, lo, hi, N: int, c: int) -> list:
    """Rows (N*c, n) of a time-major stacked signal; lo/hi per channel, every step."""
    cons = []
    if lo is not None:
        lo_full = np.tile(lo, N)
        idx = np.flatnonzero(np.isfinite(lo_full))
        if idx.size:
            cons.append(expr_rows[idx] @ x >= lo_full[idx])
    if hi is not None:
        hi_full = np.tile(hi, N)
        idx = np.flatnonzero(np.isfinite(hi_full))
        if idx.size:
            cons.append(expr_rows[idx] @ x <= hi_full[idx])
    return cons


def _solve(
    prob: cp.Problem, solver: str, solver_opts: dict | None, require_optimal: bool = True
) -> str:
    """Solve with the module's tolerances; return the cvxpy status.

    With ``require_optimal`` anything but ``"optimal"`` raises ``RuntimeError``; without it the
    caller decides (used when the solution is polished and certified afterwards), and cvxpy's
    "inaccurate" warning is silenced because the caller handles that status.
    """
    opts = {}
    if solver.upper() == "CLARABEL":
        opts.update(CLARABEL_OPTIONS)
    if solver_opts:
        opts.update(solver_opts)
    with warnings.catch_warnings():
        if not require_optimal:
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        try:
            prob.solve(solver=solver, **opts)
        except cp.SolverError as exc:
            if require_optimal:
                raise RuntimeError(f"reference solve failed: {exc}") from exc
            return "solver_error"
    if require_optimal and prob.status != cp.OPTIMAL:
        raise RuntimeError(f"reference solve not optimal: status={prob.status!r}")
    return prob.status


# --------------------------------------------------------------------------------------------
# Hankel and projection
# --------------------------------------------------------------------------------------------


def block_hankel(w, depth: int) -> np.ndarray:
    """Time-major block Hankel matrix of depth ``L`` (DESIGN.md §3), written with loops.

    ``w`` is ``(T, c)`` (a 1-D array is one channel). Column ``j`` (``j = 0 .. T-L``) is
    ``[w_j; w_{j+1}; ...; w_{j+L-1}]`` (each ``w_k`` a length-``c`` block), so the result is
    ``(L*c, T-L+1)``.
    """
    w = _as_signal(w, "w")
    T, c = w.shape
    L = int(depth)
    if L < 1 or L > T:
        raise ValueError(f"depth must be in 1..{T}, got {depth}")
    ncol = T - L + 1
    H = np.zeros((L * c, ncol))
    for j in range(ncol):
        for i in range(L):
            for ch in range(c):
                H[i * c + ch, j] = w[j + i, ch]
    return H


def rank_tolerance(M: np.ndarray, s: np.ndarray | None = None) -> float:
    """The rank tolerance of this module: ``max(M.shape) * eps * s_max``."""
    if s is None:
        s = np.linalg.svd(M, compute_uv=False)
    smax = float(s[0]) if s.size else 0.0
    return max(M.shape) * np.finfo(float).eps * smax


def numerical_rank(M) -> int:
    """Number of singular values above :func:`rank_tolerance`."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if M.size == 0:
        return 0
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s > rank_tolerance(M, s)))


def projection_matrix(Phi) -> tuple[np.ndarray, int]:
    """``Pi = pinv(Phi) Phi`` (orthogonal projector onto the row space of ``Phi``).

    Computed from a thin SVD ``Phi = U S V^T``: ``Pi = V_r V_r^T`` with ``V_r`` the right
    singular vectors whose singular values exceed ``max(Phi.shape) * eps * s_max``.
    Returns ``(Pi, rank)``.
    """
    Phi = np.asarray(Phi, dtype=float)
    _, s, Vt = np.linalg.svd(Phi, full_matrices=False)
    r = int(np.sum(s > rank_tolerance(Phi, s)))
    Vr = Vt[:r].T
    return Vr @ Vr.T, r


# --------------------------------------------------------------------------------------------
# DeePC reference
# --------------------------------------------------------------------------------------------


def deepc_cost(
    g, sigma_y, Uf, Yf, y_ref, u_ref, Q, R, lambda_g, lambda_y, reg_g, reg_y, Pi=None
) -> dict:
    """J(g, sigma_y) of DESIGN.md §4 evaluated in numpy, term by term (plain loop over k).

    ``y_ref``, ``u_ref`` are ``(N, p)``, ``(N, m)``; ``Q``, ``R`` matrices. Returns a dict with
    ``tracking``, ``input``, ``reg_g``, ``reg_y`` (unweighted regulariser values) and ``cost``.
    """
    N, p = y_ref.shape
    m = u_ref.shape[1]
    u = (Uf @ g).reshape(N, m)
    y = (Yf @ g).reshape(N, p)
    track = 0.0
    inp = 0.0
    for k in range(N):
        ey = y[k] - y_ref[k]
        eu = u[k] - u_ref[k]
        track += float(ey @ Q @ ey)
        inp += float(eu @ R @ eu)
    if reg_g == "l1":
        rg = float(np.sum(np.abs(g)))
    elif reg_g == "l2":
        rg = float(g @ g)
    elif reg_g == "projection":
        e = g - Pi @ g
        rg = float(e @ e)
    else:
        raise ValueError(f"unknown reg_g {reg_g!r}")
    s = np.ravel(sigma_y)
    if reg_y == "l1":
        ry = float(np.sum(np.abs(s)))
    elif reg_y == "l2":
        ry = float(s @ s)
    else:
        raise ValueError(f"unknown reg_y {reg_y!r}")
    cost = track + inp + lambda_g * rg + lambda_y * ry
    return {"tracking": track, "input": inp, "reg_g": rg, "reg_y": ry, "cost": cost}


def _null_space_lstsq(Cm: np.ndarray, d: np.ndarray, nx: int):
    """Minimum-norm solution of ``Cm x = d`` (least squares) and an orthonormal null basis."""
    if Cm.shape[0] == 0:
        return np.zeros(nx), np.eye(nx)
    U, s, Vt = np.linalg.svd(Cm, full_matrices=True)
    r = int(np.sum(s > rank_tolerance(Cm, s)))
    xp = Vt[:r].T @ ((U[:, :r].T @ d) / s[:r])
    return xp, Vt[r:].T


def _gradient_scale(M, b, c, x) -> float:
    return max(
        1.0,
        float(np.max(np.abs(c), initial=0.0)),
        float(np.max(np.abs(2.0 * M.T @ b), initial=0.0)),
        float(np.max(np.abs(2.0 * M.T @ (M @ x)), initial=0.0)),
    )


def _multipliers(grad, E, Ga, F):
    """``(nu, eta)`` minimising ``||(grad + E' nu + Ga' eta)_F||`` (least squares), and the
    full residual vector ``grad + E' nu + Ga' eta`` (its entries outside ``F`` are ``-xi``)."""
    K = np.vstack([E, Ga])
    if K.shape[0] == 0:
        return np.zeros(0), np.zeros(0), grad.copy()
    mult = np.linalg.lstsq(K[:, F].T, -grad[F], rcond=None)[0]
    res = grad + K.T @ mult
    return mult[: E.shape[0]], mult[E.shape[0] :], res


def kkt_certificate(M, b, l1_w, E, e, G, h, x, tol: float = 1e-9, lin=None) -> dict:
    """KKT certificate of optimality of ``x`` for the convex problem

    ``min ||M x - b||^2 + lin' x + sum_i w_i |x_i|  s.t.  E x = e,  G x <= h``
    (``w = l1_w >= 0``; ``lin`` a linear cost, default 0).

    Checks primal feasibility, then looks for multipliers: ``nu`` free for ``E``;
    ``xi_i in [-w_i, w_i]`` for every l1 component at zero (``|x_i| <= 1e-12 max(1, |x|)``);
    ``eta_j >= 0`` for every inequality at its bound (slack ``<= 1e-10 (1 + |h_j|)``), with
    ``2M'(Mx - b) + c + E' nu + xi + G_A' eta = 0`` where ``c = w_i sign(x_i)`` on the other
    l1 components. First by least squares (unique multipliers); if that choice violates a
    bound (possible only for degenerate, i.e. dependent, zero/active sets), by bounded least
    squares (``scipy.optimize.lsq_linear``, BVLS). ``ok`` means every residual is below ``tol``
    relative to its scale; the conditions are sufficient for optimality.
    """
    nx = x.size
    is_l1 = l1_w > 0
    xscale = max(1.0, float(np.max(np.abs(x))) if nx else 1.0)
    at_zero = is_l1 & (np.abs(x) <= 1e-12 * xscale)
    nonzero = is_l1 & ~at_zero
    c = np.where(nonzero, l1_w * np.sign(x), 0.0)
    if lin is not None:
        c = c + lin
    grad = 2.0 * M.T @ (M @ x - b) + c
    gscale = _gradient_scale(M, b, c, x)
    eq_res = float(np.max(np.abs(E @ x - e), initial=0.0)) if E.shape[0] else 0.0
    eq_scale = 1.0 + float(np.max(np.abs(e), initial=0.0))
    if G.shape[0]:
        slack = h - G @ x
        ineq_viol = float(np.max(-slack, initial=0.0))
        act = np.flatnonzero(slack <= 1e-10 * (1.0 + np.abs(h)))
    else:
        ineq_viol = 0.0
        act = np.zeros(0, dtype=int)
    ineq_scale = 1.0 + float(np.max(np.abs(h), initial=0.0))
    Zi = np.flatnonzero(at_zero)
    F = np.flatnonzero(~at_zero)
    # 1. least squares on the free components; xi = -residual on the zero components
    _, eta, res = _multipliers(grad, E, G[act], F)
    stat_res = float(np.max(np.abs(res[F]), initial=0.0))
    bound_viol = max(
        float(np.max(np.abs(res[Zi]) - l1_w[Zi], initial=0.0)),
        float(np.max(-eta, initial=0.0)),
    )
    method = "lstsq"
    if bound_viol > tol * gscale:
        # 2. bounded least squares over all multipliers (degenerate working sets)
        from scipy.optimize import lsq_linear

        IZ = np.zeros((nx, Zi.size))
        IZ[Zi, np.arange(Zi.size)] = 1.0
        K = np.hstack([E.T, IZ, G[act].T])
        lb = np.concatenate([np.full(E.shape[0], -np.inf), -l1_w[Zi], np.zeros(act.size)])
        ub = np.concatenate([np.full(E.shape[0], np.inf), l1_w[Zi], np.full(act.size, np.inf)])
        cs = np.maximum(np.linalg.norm(K, axis=0), 1e-300)  # column scaling
        sol = lsq_linear(K / cs, -grad, bounds=(lb * cs, ub * cs), method="bvls", tol=1e-15)
        mult = sol.x / cs
        stat_res = float(np.max(np.abs(grad + K @ mult), initial=0.0))
        bound_viol = 0.0
        method = "bvls"
    out = {
        "stationarity_residual": stat_res,
        "gradient_scale": gscale,
        "eq_residual": eq_res,
        "eq_scale": eq_scale,
        "ineq_violation": ineq_viol,
        "ineq_scale": ineq_scale,
        "n_zero": int(Zi.size),
        "n_active": int(act.size),
        "multiplier_method": method,
    }
    out["ok"] = bool(
        stat_res <= tol * gscale
        and bound_viol <= tol * gscale
        and eq_res <= tol * eq_scale
        and ineq_viol <= tol * ineq_scale
    )
    return out


def _active_set_l1_qp(M, b, l1_w, E, e, G, h, x0, thr: float, max_iter: int = 500, lin=None):
    """Primal active-set refinement, with a KKT certificate, of a convex l1 QP.

    Problem: ``min ||M x - b||^2 + lin' x + sum_i w_i |x_i| s.t. E x = e, G x <= h`` (``w_i =
    0`` for the components without an l1 term; ``lin`` default 0). Start: the solver's point
    ``x0``; l1 components with ``|x_i| <= thr * max(1, |x0|_inf)`` form the zero set, the others
    keep their signs, inequalities with slack ``<= thr * (1 + |h|)`` are active (each only if
    independent of the working set, so that multipliers are unique). Each iteration solves the
    equality- constrained least-squares problem of the working set exactly, in the free
    components (null-space method with SVDs, no normal equations: accurate for lambda_y = 1e8
    next to lambda_g = 1e-8), steps towards it until a sign change or an inactive inequality
    blocks (which then joins the working set; such a row is independent automatically), and at a
    working-set optimum either certifies (:func:`kkt_certificate`, sufficient for optimality of
    this convex problem) or releases the worst multiplier (``|xi_i| > w_i`` for a zero l1
    component, ``eta_j < 0`` for an inequality). Returns ``(x, info)`` or ``(None, info)``.
    """
    nx = x0.size
    lin0 = np.zeros(nx) if lin is None else np.asarray(lin, dtype=float)
    is_l1 = l1_w > 0
    xscale = max(1.0, float(np.max(np.abs(x0))) if nx else 1.0)
    rank_E = numerical_rank(E) if E.shape[0] else 0

    # --- initial working set ------------------------------------------------------------
    zero = is_l1 & (np.abs(x0) <= thr * xscale)
    # fixing x_Z = 0 must leave E[:, F] its full rank (else the zero rows are dependent):
    # while not, free the candidate whose column restores rank, the largest |x0_i| first.
    for _ in range(nx):
        F = np.flatnonzero(~zero)
        EF = E[:, F]
        if E.shape[0] == 0 or numerical_rank(EF) == rank_E:
            break
        U, s, _ = np.linalg.svd(EF, full_matrices=True)
        rk = int(np.sum(s > rank_tolerance(EF, s))) if s.size else 0
        W = U[:, rk:]  # left null vectors of E[:, F]
        Zi = np.flatnonzero(zero)
        fixes = Zi[np.linalg.norm(W.T @ E[:, Zi], axis=0) > 1e-9 * max(1.0, np.abs(E).max())]
        if fixes.size == 0:
            break
        zero[fixes[np.argmax(np.abs(x0[fixes]))]] = False
    active = np.zeros(G.shape[0], dtype=bool)
    if G.shape[0]:
        F = np.flatnonzero(~zero)
        basis = []
        for row in E[:, F]:
            _gram_schmidt_add(basis, row)
        slack = h - G @ x0
        cand = np.flatnonzero(slack <= thr * (1.0 + np.abs(h)))
        for j in cand[np.argsort(slack[cand], kind="stable")]:
            active[j] = _gram_schmidt_add(basis, G[j, F])
    sign = np.where(is_l1 & ~zero, np.sign(x0), 0.0)
    sign[is_l1 & ~zero & (sign == 0)] = 1.0

    def reduced_working_set():
        F = np.flatnonzero(~zero)
        act = np.flatnonzero(active)
        return F, act, np.vstack([E[:, F], G[act][:, F]]), np.concatenate([e, h[act]])

    # start: the nearest point of x0 satisfying the working set's equalities
    F, act, CF, d = reduced_working_set()
    x = np.zeros(nx)
    x[F] = x0[F]
    if CF.shape[0]:
        x[F] -= np.linalg.lstsq(CF, CF @ x0[F] - d, rcond=None)[0]
    info = {"threshold": thr, "iterations": 0, "releases": 0, "blocks": 0}
    for it in range(max_iter):
        info["iterations"] = it + 1
        F, act, CF, d = reduced_working_set()
        c = np.where(is_l1 & ~zero, l1_w * sign, 0.0) + lin0
        xp, Zb = _null_space_lstsq(CF, d, F.size)
        dx = np.zeros(nx)
        ray = False
        if Zb.shape[1]:
            MF = M[:, F]
            A = MF @ Zb
            bp = b - MF @ xp
            cz = Zb.T @ c[F]
            Ua, sa, Vta = np.linalg.svd(A, full_matrices=False)
            ra = int(np.sum(sa > rank_tolerance(A, sa))) if sa.size else 0
            Ua, sa, Va = Ua[:, :ra], sa[:ra], Vta[:ra].T
            z_cur = Zb.T @ (x[F] - xp)
            flat = cz - Va @ (Va.T @ cz)  # linear cost along the flat directions null(A)
            if np.linalg.norm(flat) > 1e-12 * max(1.0, np.linalg.norm(cz)):
                dx[F] = -Zb @ flat  # descent ray: the working-set problem is unbounded
                ray = True
            else:
                z = Va @ ((Ua.T @ bp) / sa) - 0.5 * Va @ ((Va.T @ cz) / sa**2)
                # along the flat directions stay where the current point is
                z = z + (z_cur - Va @ (Va.T @ z_cur))
                dx[F] = (xp + Zb @ z) - x[F]
        else:
            dx[F] = xp - x[F]
        # ratio test: signs of the non-zero l1 components and inactive inequalities
        alpha = np.inf if ray else 1.0
        block = None
        nzl = np.flatnonzero(is_l1 & ~zero)
        dec = nzl[sign[nzl] * dx[nzl] < 0]
        if dec.size:
            steps = np.clip(sign[dec] * x[dec], 0.0, None) / (-sign[dec] * dx[dec])
            j = int(np.argmin(steps))
            if steps[j] < alpha:
                alpha, block = float(steps[j]), ("l1", int(dec[j]))
        if G.shape[0]:
            inact = np.flatnonzero(~active)
            Gd = G[inact] @ dx
            # moving towards the bound (ignore rounding-level components of the direction)
            towards = Gd > 1e-14 * np.linalg.norm(G[inact], axis=1) * np.linalg.norm(dx)
            inc = inact[towards]
            if inc.size:
                steps = np.clip(h[inc] - G[inc] @ x, 0.0, None) / Gd[towards]
                j = int(np.argmin(steps))
                if steps[j] < alpha:
                    alpha, block = float(steps[j]), ("ineq", int(inc[j]))
        if not np.isfinite(alpha):
            info["failure"] = "unbounded working-set problem"
            return None, info
        x = x + alpha * dx
        x[zero] = 0.0
        if block is not None:
            info["blocks"] += 1
            if block[0] == "l1":
                zero[block[1]] = True
                sign[block[1]] = 0.0
                x[block[1]] = 0.0
            else:
                active[block[1]] = True
            continue
        cert = kkt_certificate(M, b, l1_w, E, e, G, h, x, lin=lin)
        if cert["ok"]:
            info.update(cert)
            info["certified"] = True
            return x, info
        # working-set multipliers (unique): release the worst violation
        grad = 2.0 * M.T @ (M @ x - b) + c
        _, eta, res = _multipliers(grad, E, G[act], F)
        Zi = np.flatnonzero(zero)
        xi = -res[Zi]
        v_xi = np.abs(xi) - l1_w[Zi]
        tol = 1e-9 * cert["gradient_scale"]
        worst_xi = float(np.max(v_xi, initial=-np.inf))
        worst_eta = float(np.max(-eta, initial=-np.inf))
        if max(worst_xi, worst_eta) <= tol:
            info.update(cert)
            info["certified"] = False
            info["failure"] = "working-set optimum not certified"
            return None, info
        info["releases"] += 1
        if worst_xi >= worst_eta:
            k = int(np.argmax(v_xi))
            zero[Zi[k]] = False
            sign[Zi[k]] = np.sign(xi[k])
        else:
            active[act[int(np.argmax(-eta))]] = False
    info["failure"] = "iteration limit"
    return None, info


def _gram_schmidt_add(basis: list, row: np.ndarray) -> bool:
    """Append ``row`` (orthonormalised) to ``basis`` if it is independent of it."""
    v = np.asarray(row, dtype=float).copy()
    for _ in range(2):  # twice for numerical orthogonality
        for q in basis:
            v -= (q @ v) * q
    nv = np.linalg.norm(v)
    if nv > 1e-9 * max(float(np.linalg.norm(row)), 1e-300):
        basis.append(v / nv)
        return True
    return False


def _polish_l1_qp(M, b, l1_w, E, e, G, h, x0, max_iter: int = 50, lin=None):
    """Run :func:`_active_set_l1_qp` from ``x0`` with two zero-set thresholds."""
    tried = []
    for thr in (1e-7, 1e-5):
        x, info = _active_set_l1_qp(M, b, l1_w, E, e, G, h, x0, thr, max_iter=max_iter, lin=lin)
        tried.append(info)
        if x is not None:
            info["tried"] = tried[:-1]
            return x, info
    return None, {"tried": tried}


def _nearly_feasible(x, E, e, G, h, tol: float = 1e-9) -> bool:
    """``E x = e`` and ``G x <= h`` to ``tol`` relative (scale ``1 + max|e|``, ``1 + max|h|``)."""
    ok = True
    if E.shape[0]:
        ok &= float(np.max(np.abs(E @ x - e))) <= tol * (1.0 + float(np.max(np.abs(e))))
    if G.shape[0]:
        ok &= float(np.max(G @ x - h)) <= tol * (1.0 + float(np.max(np.abs(h))))
    return bool(ok)


def _deepc_qp_data(
    Up,
    Yp,
    Uf,
    Yf,
    FQ,
    FR,
    r_vec,
    ur_vec,
    uini_vec,
    yini_vec,
    Nb,
    lambda_g,
    lambda_y,
    reg_g,
    reg_y,
    umin,
    umax,
    ymin,
    ymax,
    N,
):
    """§4 as ``min ||M x - b||^2 + sum w_i |x_i|  s.t.  E x = e, G x <= h``, x = [g; sigma_y]."""
    Nc = Up.shape[1]
    ns = Yp.shape[0]
    nx = Nc + ns
    blocks_M = [np.hstack([FQ @ Yf, np.zeros((FQ.shape[0], ns))])]
    blocks_b = [FQ @ r_vec]
    blocks_M.append(np.hstack([FR @ Uf, np.zeros((FR.shape[0], ns))]))
    blocks_b.append(FR @ ur_vec)
    if reg_g == "l2":
        blocks_M.append(np.hstack([np.sqrt(lambda_g) * np.eye(Nc), np.zeros((Nc, ns))]))
        blocks_b.append(np.zeros(Nc))
    elif reg_g == "projection" and Nb.shape[1]:
        k = Nb.shape[1]
        blocks_M.append(np.hstack([np.sqrt(lambda_g) * Nb.T, np.zeros((k, ns))]))
        blocks_b.append(np.zeros(k))
    if reg_y == "l2":
        blocks_M.append(np.hstack([np.zeros((ns, Nc)), np.sqrt(lambda_y) * np.eye(ns)]))
        blocks_b.append(np.zeros(ns))
    M = np.vstack(blocks_M)
    b = np.concatenate(blocks_b)
    l1_w = np.zeros(nx)
    if reg_g == "l1":
        l1_w[:Nc] = lambda_g
    if reg_y == "l1":
        l1_w[Nc:] = lambda_y
    E = np.block([[Up, np.zeros((Up.shape[0], ns))], [Yp, -np.eye(ns)]])
    e = np.concatenate([uini_vec, yini_vec])
    G_rows, h_rows = [], []
    for rows, lo, hi in ((Uf, umin, umax), (Yf, ymin, ymax)):
        rows_x = np.hstack([rows, np.zeros((rows.shape[0], ns))])
        if hi is not None:
            hv = np.tile(hi, N)
            idx = np.flatnonzero(np.isfinite(hv))
            G_rows.append(rows_x[idx])
            h_rows.append(hv[idx])
        if lo is not None:
            lv = np.tile(lo, N)
            idx = np.flatnonzero(np.isfinite(lv))
            G_rows.append(-rows_x[idx])
            h_rows.append(-lv[idx])
    G = np.vstack(G_rows) if G_rows else np.zeros((0, nx))
    h = np.concatenate(h_rows) if h_rows else np.zeros(0)
    return M, b, l1_w, E, e, G, h


def reference_deepc(
    u_data,
    y_data,
    T_ini: int,
    N: int,
    u_ini,
    y_ini,
    y_ref,
    *,
    Q=100.0,
    R=1.0,
    lambda_g: float = 0.03,
    lambda_y: float = 1e4,
    reg_g: str = "l1",
    reg_y: str = "l1",
    u_ref=None,
    u_min=None,
    u_max=None,
    y_min=None,
    y_max=None,
    solver: str = "CLARABEL",
    solver_opts: dict | None = None,
    polish: bool = True,
) -> dict:
    """Solve the DeePC problem of DESIGN.md §4 exactly as written, with cvxpy.

    Decision ``g`` (``Nc``), ``sigma_y`` (``p*T_ini``); ``u = Uf g``, ``y = Yf g`` (time-major,
    reshaped ``(N, m)``, ``(N, p)``)::

        J = sum_k (y_k - r_k)' Q (y_k - r_k) + (u_k - u_r,k)' R (u_k - u_r,k)
            + lambda_g reg_g(g) + lambda_y reg_y(sigma_y)
        s.t. Up g = vec(u_ini), Yp g = vec(y_ini) + sigma_y, box bounds on u_k, y_k.

    No factor 1/2, constants included, no epsilon regularisation.

    Numerics: cvxpy + Clarabel with :data:`CLARABEL_OPTIONS`. The slack is solved for as
    ``s = kappa * sigma_y`` with ``kappa = lambda_y`` ("l1") or ``sqrt(lambda_y)`` ("l2")
    when ``lambda_y > 1`` (the same problem; a change of variable that keeps Clarabel's KKT
    system better scaled). The projection regulariser enters as ``||N' g||^2`` with ``N`` an
    orthonormal basis of ``null(Phi)`` (equal to ``||(I - Pi) g||^2``).

    With ``polish=True`` (default) the solver's point is refined by an exact active-set method
    on the same problem written in numpy and accepted only with a KKT certificate
    (:func:`kkt_certificate`, 1e-9 relative). Starting points, in order, until one is
    certified: the requested solver; Clarabel without dynamic regularisation; PROXQP
    (:data:`PROXQP_OPTIONS`). For problems without l1 terms and without bounds the exact
    equality-constrained least-squares solution is computed directly if the solver fails
    (seen with lambda_g = 1e-8 on noise-free data: Clarabel reports "infeasible"). An
    uncertified point is returned only if cvxpy reported ``"optimal"``; otherwise
    ``RuntimeError``. With ``polish=False`` only cvxpy's ``"optimal"`` is accepted.

    Returns a dict with ``cost`` (J recomputed in numpy from the returned solution; when the
    solver reported "optimal" it must agree with cvxpy's optimal value to
    :data:`COST_AGREEMENT_RTOL`, and cvxpy's objective expression evaluated at the solver's
    point must agree with the numpy J to 1e-9), ``g``, ``sigma_y`` ``(T_ini, p)``, ``u``
    ``(N, m)``, ``y`` ``(N, p)``, ``status`` (always ``"optimal"``), ``solver`` and
    ``solver_status`` (of the accepted starting point), ``polished``/``certified``, the cost
    ``terms``, ``cvxpy_value``, ``polish_info`` and the ``attempts`` history.
    """
    u_data = _as_signal(u_data, "u_data")
    y_data = _as_signal(y_data, "y_data")
    if u_data.shape[0] != y_data.shape[0]:
        raise ValueError("u_data and y_data must have the same length")
    m = u_data.shape[1]
    p = y_data.shape[1]
    T_ini = int(T_ini)
    N = int(N)
    L = T_ini + N

    Hu = block_hankel(u_data, L)
    Hy = block_hankel(y_data, L)
    Up, Uf = Hu[: m * T_ini], Hu[m * T_ini :]
    Yp, Yf = Hy[: p * T_ini], Hy[p * T_ini :]
    Nc = Hu.shape[1]
    ns = p * T_ini

    u_ini = _window(u_ini, T_ini, m, "u_ini")
    y_ini = _window(y_ini, T_ini, p, "y_ini")
    uini_vec = u_ini.reshape(-1)  # time-major vec
    yini_vec = y_ini.reshape(-1)

    Qm = _weight(Q, p, "Q")
    Rm = _weight(R, m, "R")
    r = _trajectory(y_ref, N, p, "y_ref")
    ur = _trajectory(u_ref, N, m, "u_ref", default_zero=True)
    umin = _bound(u_min, m, "u_min", -1.0)
    umax = _bound(u_max, m, "u_max", +1.0)
    ymin = _bound(y_min, p, "y_min", -1.0)
    ymax = _bound(y_max, p, "y_max", +1.0)
    _check_bounds(umin, umax, "u")
    _check_bounds(ymin, ymax, "y")
    lambda_g = float(lambda_g)
    lambda_y = float(lambda_y)
    if lambda_g < 0 or lambda_y < 0:
        raise ValueError("lambda_g and lambda_y must be >= 0")
    if reg_g not in ("l1", "l2", "projection"):
        raise ValueError(f"reg_g must be 'l1', 'l2' or 'projection', got {reg_g!r}")
    if reg_y not in ("l1", "l2"):
        raise ValueError(f"reg_y must be 'l1' or 'l2', got {reg_y!r}")

    # sum_k e_k' Q e_k = || (I_N kron F_Q) e ||^2 with F_Q' F_Q = Q (constants kept).
    FQ = np.kron(np.eye(N), _sqrt_factor(Qm))
    FR = np.kron(np.eye(N), _sqrt_factor(Rm))
    r_vec = r.reshape(-1)
    ur_vec = ur.reshape(-1)

    Pi = None
    Nb = None
    if reg_g == "projection":
        Phi = np.vstack([Up, Yp, Uf])
        # one full SVD: Pi = V_r V_r' (as projection_matrix) and N = V_0, an orthonormal basis of
        # null(Phi); ||(I - Pi) g||^2 = ||N' g||^2 = ||g - V_r V_r' g||^2.
        _, s_phi, Vt_phi = np.linalg.svd(Phi, full_matrices=True)
        rank_phi = int(np.sum(s_phi > rank_tolerance(Phi, s_phi)))
        Vr = Vt_phi[:rank_phi].T
        Pi = Vr @ Vr.T
        Nb = Vt_phi[rank_phi:].T

    # ---- cvxpy formulation (as written in §4) -------------------------------------------
    # change of variable sigma_y = s_hat / kappa so that lambda_y * reg_y(sigma_y) is reg_y(s_hat)
    kappa = (lambda_y if reg_y == "l1" else np.sqrt(lambda_y)) if lambda_y > 1.0 else 1.0
    g = cp.Variable(Nc, name="g")
    s_hat = cp.Variable(ns, name="sigma_y_scaled")  # sigma_y = s_hat / kappa
    sigma = s_hat / kappa

    tracking = cp.sum_squares(FQ @ Yf @ g - FQ @ r_vec)
    effort = cp.sum_squares(FR @ Uf @ g - FR @ ur_vec)
    if reg_g == "l1":
        rg = cp.norm1(g)
    elif reg_g == "l2":
        rg = cp.sum_squares(g)
    else:
        rg = cp.sum_squares(Nb.T @ g) if Nb.shape[1] else cp.Constant(0.0)
    ry = cp.norm1(sigma) if reg_y == "l1" else cp.sum_squares(sigma)

    objective = tracking + effort + lambda_g * rg + lambda_y * ry
    constraints = [Up @ g == uini_vec, Yp @ g == yini_vec + sigma]
    constraints += _box_constraints(Uf, g, umin, umax, N, m)
    constraints += _box_constraints(Yf, g, ymin, ymax, N, p)

    prob = cp.Problem(cp.Minimize(objective), constraints)

    # ---- numpy data of the same problem, x = [g; sigma_y], for the polish/certificate ------
    if polish:
        M, bvec, l1_w, E, e, G, h = _deepc_qp_data(
            Up,
            Yp,
            Uf,
            Yf,
            FQ,
            FR,
            r_vec,
            ur_vec,
            uini_vec,
            yini_vec,
            Nb,
            lambda_g,
            lambda_y,
            reg_g,
            reg_y,
            umin,
            umax,
            ymin,
            ymax,
            N,
        )

    # Attempts: the requested solver; then (only with polish, i.e. with a certificate to
    # decide) Clarabel without dynamic regularisation and PROXQP as second opinions. Whatever
    # solver produced the starting point, an accepted polished point carries a KKT
    # certificate computed here in numpy, so the answer does not depend on the solver.
    attempts = [(solver, solver_opts)]
    # all-quadratic and equality-constrained: the polish below is the exact closed form
    closed_form = polish and not np.any(l1_w > 0) and G.shape[0] == 0
    if polish and not closed_form:
        if solver.upper() == "CLARABEL":
            attempts.append(
                (solver, {**(solver_opts or {}), "dynamic_regularization_enable": False})
            )
        attempts.append(("PROXQP", dict(PROXQP_OPTIONS)))
    history = []
    result = None
    fallback = None
    for solver_name, opts in attempts:
        g.value = None  # no stale point from a previous attempt
        s_hat.value = None
        solver_status = _solve(prob, solver_name, opts, require_optimal=not polish)
        record = {"solver": solver_name, "solver_status": solver_status}
        history.append(record)
        if g.value is None or s_hat.value is None:
            continue
        g_ipm = np.asarray(g.value, dtype=float).copy()
        s_ipm = np.asarray(s_hat.value, dtype=float) / kappa
        J_ipm = deepc_cost(
            g_ipm, s_ipm, Uf, Yf, r, ur, Qm, Rm, lambda_g, lambda_y, reg_g, reg_y, Pi=Pi
        )["cost"]
        # cvxpy's objective evaluated at the returned point: the same function, to rounding.
        J_expr = float(prob.objective.value)
        if not np.isclose(J_ipm, J_expr, rtol=1e-9, atol=1e-12):
            raise RuntimeError(
                f"numpy cost {J_ipm!r} != cvxpy objective at the solution {J_expr!r}"
            )
        point = {
            "g": g_ipm,
            "s": s_ipm,
            "J_ipm": J_ipm,
            "start_feasible": polish
            and _nearly_feasible(np.concatenate([g_ipm, s_ipm]), E, e, G, h),
            "value": float(prob.value),
            "solver": solver_name,
            "solver_status": solver_status,
            "polished": False,
            "polish_info": None,
        }
        if not polish:
            result = point
            break
        x_pol, polish_info = _polish_l1_qp(
            M, bvec, l1_w, E, e, G, h, np.concatenate([g_ipm, s_ipm])
        )
        record["polish"] = polish_info
        if x_pol is not None:
            point.update(g=x_pol[:Nc].copy(), s=x_pol[Nc:].copy(), polished=True)
            point["polish_info"] = polish_info
            result = point
            break
        if solver_status == cp.OPTIMAL and fallback is None:
            point["polish_info"] = polish_info
            fallback = point
    if result is None:
        result = fallback
    if result is None and closed_form:
        # all-quadratic, equality-constrained: the polish is the exact closed form (a null-space
        # least-squares solve) and needs no starting point; seen needed for lambda_g = 1e-8 with
        # noise-free data, where Clarabel reports "infeasible" and PROXQP hits its limit.
        x_pol, polish_info = _polish_l1_qp(M, bvec, l1_w, E, e, G, h, np.zeros(Nc + ns))
        history.append({"solver": "numpy-kkt", "polish": polish_info})
        if x_pol is not None:
            J0 = deepc_cost(
                x_pol[:Nc], x_pol[Nc:], Uf, Yf, r, ur, Qm, Rm, lambda_g, lambda_y, reg_g, reg_y,
                Pi=Pi,
            )["cost"]  # fmt: skip
            result = {
                "g": x_pol[:Nc].copy(),
                "s": x_pol[Nc:].copy(),
                "J_ipm": J0,
                "value": J0,
                "solver": "numpy-kkt",
                "solver_status": "closed_form",
                "polished": True,
                "polish_info": polish_info,
            }
    if result is None:
        raise RuntimeError(f"reference solve not optimal and no KKT certificate: {history}")

    g_val, s_val = result["g"], result["s"]
    terms = deepc_cost(g_val, s_val, Uf, Yf, r, ur, Qm, Rm, lambda_g, lambda_y, reg_g, reg_y, Pi=Pi)
    J = terms["cost"]
    cvx_value = result["value"]
    if result["solver_status"] == cp.OPTIMAL:
        # the solver's optimal value agrees with J at the (polished) solution.
        if not np.isclose(J, cvx_value, rtol=COST_AGREEMENT_RTOL, atol=1e-9):
            raise RuntimeError(
                f"numpy cost {J!r} != {result['solver']} optimal value {cvx_value!r}"
            )
    elif result.get("start_feasible") and J > result["J_ipm"] + COST_AGREEMENT_RTOL * max(
        1.0, abs(result["J_ipm"])
    ):
        # the solver was inaccurate (Clarabel: seen 0.5 % on l1 problems) but the polished
        # point carries a KKT certificate; it cannot be worse than a feasible start.
        raise RuntimeError(f"certified cost {J!r} above the solver's point {result['J_ipm']!r}")
    status = "optimal"

    return {
        "cost": J,
        "g": g_val,
        "sigma_y": s_val.reshape(T_ini, p),
        "u": (Uf @ g_val).reshape(N, m),
        "y": (Yf @ g_val).reshape(N, p),
        "status": status,
        "solver": result["solver"],
        "solver_status": result["solver_status"],
        "polished": result["polished"],
        "certified": result["polished"],
        "terms": terms,
        "cvxpy_value": cvx_value,
        "polish_info": result["polish_info"],
        "attempts": history,
    }


def evaluate_deepc(
    u_data,
    y_data,
    T_ini: int,
    N: int,
    u_ini,
    y_ini,
    y_ref,
    g,
    sigma_y=None,
    *,
    Q=100.0,
    R=1.0,
    lambda_g: float = 0.03,
    lambda_y: float = 1e4,
    reg_g: str = "l1",
    reg_y: str = "l1",
    u_ref=None,
) -> dict:
    """J of DESIGN.md §4 and the constraint residuals at a given ``g`` (e.g. a library's).

    ``sigma_y`` defaults to ``Yp g - vec(y_ini)`` (the value the equality constraint forces).
    Returns ``dict(cost, terms, u (N, m), y (N, p), sigma_y (T_ini, p), eq_u = Up g - vec(u_ini),
    eq_y = Yp g - vec(y_ini) - sigma_y)``.
    """
    u_data = _as_signal(u_data, "u_data")
    y_data = _as_signal(y_data, "y_data")
    m = u_data.shape[1]
    p = y_data.shape[1]
    T_ini = int(T_ini)
    N = int(N)
    L = T_ini + N
    Hu = block_hankel(u_data, L)
    Hy = block_hankel(y_data, L)
    Up, Uf = Hu[: m * T_ini], Hu[m * T_ini :]
    Yp, Yf = Hy[: p * T_ini], Hy[p * T_ini :]
    g = np.asarray(g, dtype=float).reshape(-1)
    if g.size != Hu.shape[1]:
        raise ValueError(f"g must have {Hu.shape[1]} entries, got {g.size}")
    uini_vec = _window(u_ini, T_ini, m, "u_ini").reshape(-1)
    yini_vec = _window(y_ini, T_ini, p, "y_ini").reshape(-1)
    if sigma_y is None:
        s = Yp @ g - yini_vec
    else:
        s = _window(sigma_y, T_ini, p, "sigma_y").reshape(-1)
    Pi = projection_matrix(np.vstack([Up, Yp, Uf]))[0] if reg_g == "projection" else None
    terms = deepc_cost(
        g,
        s,
        Uf,
        Yf,
        _trajectory(y_ref, N, p, "y_ref"),
        _trajectory(u_ref, N, m, "u_ref", default_zero=True),
        _weight(Q, p, "Q"),
        _weight(R, m, "R"),
        float(lambda_g),
        float(lambda_y),
        reg_g,
        reg_y,
        Pi=Pi,
    )
    return {
        "cost": terms["cost"],
        "terms": terms,
        "u": (Uf @ g).reshape(N, m),
        "y": (Yf @ g).reshape(N, p),
        "sigma_y": s.reshape(T_ini, p),
        "eq_u": Up @ g - uini_vec,
        "eq_y": Yp @ g - yini_vec - s,
    }


# --------------------------------------------------------------------------------------------
# model-based references
# --------------------------------------------------------------------------------------------


def observability_matrix(A, C, k: int) -> np.ndarray:
    """``[C; CA; ...; CA^{k-1}]``."""
    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float)
    rows = []
    Ak = np.eye(A.shape[0])
    for _ in range(k):
        rows.append(C @ Ak)
        Ak = Ak @ A
    return np.vstack(rows)


def observability_index(A, C) -> int:
    """Smallest ``k`` with ``rank [C; ...; CA^{k-1}] = n``; raises if (A, C) is unobservable."""
    n = np.asarray(A).shape[0]
    for k in range(1, n + 1):
        if numerical_rank(observability_matrix(A, C, k)) == n:
            return k
    raise ValueError("(A, C) is not observable")


def condensed_prediction(A, B, C, D, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(O, Gamma)`` with ``vec(y_{0..k-1}) = O x_0 + Gamma vec(u_{0..k-1})`` (time-major).

    ``y_i = C A^i x_0 + sum_{j<i} C A^{i-1-j} B u_j + D u_i``; built with loops.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float)
    p, m = D.shape
    Ob = observability_matrix(A, C, k)
    G = np.zeros((k * p, k * m))
    for i in range(k):
        G[i * p : (i + 1) * p, i * m : (i + 1) * m] = D
        for j in range(i):
            G[i * p : (i + 1) * p, j * m : (j + 1) * m] = (
                C @ np.linalg.matrix_power(A, i - 1 - j) @ B
            )
    return Ob, G


def mpc_reference(
    A,
    B,
    C,
    D,
    x0,
    N: int,
    y_ref,
    Q,
    R,
    u_ref=None,
    u_min=None,
    u_max=None,
    y_min=None,
    y_max=None,
    R_delta=0.0,
    du_min=None,
    du_max=None,
    u_prev=None,
) -> dict:
    """Model-based MPC plan from the true state (condensed least squares).

    With ``R_delta`` (scalar or ``(m, m)``) the cost gets ``sum_k |u_k - u_{k-1}|^2_{R_delta}``
    and ``du_min <= u_k - u_{k-1} <= du_max`` (``k = 0 .. N-1``), ``u_{-1} = u_prev`` (the
    last applied input; default 0).

    ``y = O x0 + Gamma u``; minimises ``sum_k (y_k - r_k)'Q(y_k - r_k) + (u_k - u_r,k)'R(...)``
    (the tracking part of DESIGN.md §4, no 1/2, constants included). Without bounds: closed form
    by ``numpy.linalg.lstsq`` on the stacked weighted residual (minimum-norm ``u`` if not
    unique); with bounds (``u_min``/``u_max``, and ``y_min``/``y_max`` as extras): cvxpy/Clarabel,
    then the exact active-set polish with a KKT certificate used by :func:`reference_deepc`.
    Returns ``dict(u (N, m), y (N, p), cost, status, certified)``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float)
    p, m = D.shape
    N = int(N)
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    Qm = _weight(Q, p, "Q")
    Rm = _weight(R, m, "R")
    r = _trajectory(y_ref, N, p, "y_ref")
    ur = _trajectory(u_ref, N, m, "u_ref", default_zero=True)
    umin = _bound(u_min, m, "u_min", -1.0)
    umax = _bound(u_max, m, "u_max", +1.0)
    ymin = _bound(y_min, p, "y_min", -1.0)
    ymax = _bound(y_max, p, "y_max", +1.0)
    _check_bounds(umin, umax, "u")
    _check_bounds(ymin, ymax, "y")
    Dm = _weight(R_delta, m, "R_delta")
    dmin = _bound(du_min, m, "du_min", -1.0)
    dmax = _bound(du_max, m, "du_max", +1.0)
    _check_bounds(dmin, dmax, "du")
    uprev = np.zeros(m) if u_prev is None else np.asarray(u_prev, dtype=float).reshape(m)

    Ob, G = condensed_prediction(A, B, C, D, N)
    free = Ob @ x0
    FQ = np.kron(np.eye(N), _sqrt_factor(Qm))
    FR = np.kron(np.eye(N), _sqrt_factor(Rm))
    FD = np.kron(np.eye(N), _sqrt_factor(Dm))
    # Delta u = Dd u - d0 with u_{-1} = u_prev
    Dd = np.eye(N * m) - np.eye(N * m, k=-m)
    d0 = np.zeros(N * m)
    d0[:m] = uprev
    M = np.vstack([FQ @ G, FR, FD @ Dd])
    b = np.concatenate([FQ @ (r.reshape(-1) - free), FR @ ur.reshape(-1), FD @ d0])

    bounded = any(v is not None for v in (umin, umax, ymin, ymax, dmin, dmax))
    certified = False
    if not bounded:
        u_vec = np.linalg.lstsq(M, b, rcond=None)[0]
        status = "closed_form"
    else:
        # inequality rows Gi u <= hi: input bounds, and output bounds shifted by y_free
        Gi_rows, hi_rows = [], []
        Iu = np.eye(N * m)
        for rows, lo, hi, shift in ((Iu, umin, umax, np.zeros(N * m)), (G, ymin, ymax, free)):
            if hi is not None:
                hv = np.tile(hi, N) - shift
                idx = np.flatnonzero(np.isfinite(hv))
                Gi_rows.append(rows[idx])
                hi_rows.append(hv[idx])
            if lo is not None:
                lv = np.tile(lo, N) - shift
                idx = np.flatnonzero(np.isfinite(lv))
                Gi_rows.append(-rows[idx])
                hi_rows.append(-lv[idx])
        for bnd, sign in ((dmax, 1.0), (dmin, -1.0)):
            if bnd is not None:
                hv = np.tile(bnd, N) + d0
                idx = np.flatnonzero(np.isfinite(hv))
                Gi_rows.append(sign * Dd[idx])
                hi_rows.append(sign * hv[idx])
        Gi = np.vstack(Gi_rows)
        hi_vec = np.concatenate(hi_rows)
        u = cp.Variable(N * m, name="u")
        cons = [Gi @ u <= hi_vec] if Gi.shape[0] else []
        prob = cp.Problem(cp.Minimize(cp.sum_squares(M @ u - b)), cons)
        status = _solve(prob, "CLARABEL", None, require_optimal=False)
        if u.value is None:
            raise RuntimeError(f"MPC reference solve failed: status={status!r}")
        u_vec = np.asarray(u.value, dtype=float).copy()
        # exact active-set polish with a KKT certificate (no l1 terms, no equalities)
        x_pol, _ = _polish_l1_qp(
            M, b, np.zeros(N * m), np.zeros((0, N * m)), np.zeros(0), Gi, hi_vec, u_vec
        )
        if x_pol is not None:
            u_vec = x_pol
            certified = True
        elif status != cp.OPTIMAL:
            raise RuntimeError(f"MPC reference not optimal: status={status!r}, no certificate")
        status = "optimal"

    y_vec = free + G @ u_vec
    U = u_vec.reshape(N, m)
    Y = y_vec.reshape(N, p)
    cost = 0.0
    for k in range(N):
        ey = Y[k] - r[k]
        eu = U[k] - ur[k]
        du = U[k] - (uprev if k == 0 else U[k - 1])
        cost += float(ey @ Qm @ ey + eu @ Rm @ eu + du @ Dm @ du)
    return {"u": U, "y": Y, "cost": cost, "status": status, "certified": certified}


def state_from_window(A, B, C, D, u_ini, y_ini) -> np.ndarray:
    """The true state ``x_t`` after the window ``u_{t-T_ini..t-1}``, ``y_{t-T_ini..t-1}``.

    Least squares on the observability matrix for ``x_{t-T_ini}``, then propagated through the
    window's inputs. Requires ``T_ini >=`` the observability index (raises ``ValueError``).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    D = np.asarray(D, dtype=float)
    p, m = D.shape
    n = A.shape[0]
    u_ini = _as_signal(u_ini, "u_ini").reshape(-1, m)
    y_ini = _as_signal(y_ini, "y_ini").reshape(-1, p)
    T_ini = u_ini.shape[0]
    if y_ini.shape[0] != T_ini:
        raise ValueError("u_ini and y_ini must have the same length")
    Ob, G = condensed_prediction(A, B, C, D, T_ini)
    rk = numerical_rank(Ob)
    if rk < n:
        raise ValueError(
            f"T_ini={T_ini} is shorter than the observability index "
            f"(rank of the observability matrix {rk} < n={n})"
        )
    x_start = np.linalg.lstsq(Ob, y_ini.reshape(-1) - G @ u_ini.reshape(-1), rcond=None)[0]
    x = x_start
    for k in range(T_ini):
        x = A @ x + B @ u_ini[k]
    return x


# --------------------------------------------------------------------------------------------
# random systems and data
# --------------------------------------------------------------------------------------------


def _ctrb(A, B) -> np.ndarray:
    n = A.shape[0]
    blocks = []
    M = B
    for _ in range(n):
        blocks.append(M)
        M = A @ M
    return np.hstack(blocks)


def _well_conditioned_rank(M: np.ndarray, n: int, min_ratio: float = 1e-4) -> bool:
    s = np.linalg.svd(M, compute_uv=False)
    return s.size >= n and s[n - 1] > min_ratio * s[0]


def random_system(n: int, m: int, p: int, rng: np.random.Generator, stable: bool = True):
    """Random discrete ``(A, B, C, D=0)``, controllable and observable (well conditioned).

    ``stable=True``: spectral radius drawn in [0.5, 0.95]; ``stable=False``: in [1.02, 1.2].
    """
    for _ in range(1000):
        A0 = rng.standard_normal((n, n))
        rho0 = np.max(np.abs(np.linalg.eigvals(A0)))
        if rho0 < 1e-8:
            continue
        rho = rng.uniform(0.5, 0.95) if stable else rng.uniform(1.02, 1.2)
        A = A0 * (rho / rho0)
        B = rng.standard_normal((n, m))
        C = rng.standard_normal((p, n))
        D = np.zeros((p, m))
        if _well_conditioned_rank(_ctrb(A, B), n) and _well_conditioned_rank(
            observability_matrix(A, C, n), n
        ):
            return A, B, C, D
    raise RuntimeError("could not draw a controllable and observable system")


def _simulate(A, B, C, D, x0, u) -> tuple[np.ndarray, np.ndarray]:
    """States (T+1, n) and noise-free outputs (T, p): y_t = C x_t + D u_t."""
    T = u.shape[0]
    n = A.shape[0]
    p = C.shape[0]
    x = np.zeros((T + 1, n))
    y = np.zeros((T, p))
    x[0] = x0
    for t in range(T):
        y[t] = C @ x[t] + D @ u[t]
        x[t + 1] = A @ x[t] + B @ u[t]
    return x, y


def random_data(
    A,
    B,
    C,
    D,
    T: int,
    rng: np.random.Generator,
    u_std: float = 1.0,
    noise_std: float = 0.0,
    x0=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian input ``u (T, m)`` and output ``y (T, p)`` (additive Gaussian output noise).

    ``x_{t+1} = A x_t + B u_t``, ``y_t = C x_t + D u_t (+ noise)``, ``x_0`` standard normal
    unless given.
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if x0 is None:
        x0 = rng.standard_normal(n)
    u = u_std * rng.standard_normal((T, m))
    _, y = _simulate(A, B, C, D, np.asarray(x0, dtype=float), u)
    if noise_std > 0:
        y = y + noise_std * rng.standard_normal((T, p))
    return u, y


def window_from_sim(
    A,
    B,
    C,
    D,
    T_ini: int,
    rng: np.random.Generator,
    u_std: float = 1.0,
    x0=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A fresh noise-free trajectory: ``(u_ini (T_ini, m), y_ini (T_ini, p), x_t)``.

    ``x_t`` is the true state right after the window (the state the plan starts from).
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    n, m = A.shape[0], B.shape[1]
    if x0 is None:
        x0 = rng.standard_normal(n)
    u = u_std * rng.standard_normal((T_ini, m))
    x, y = _simulate(A, B, C, D, np.asarray(x0, dtype=float), u)
    return u, y, x[-1].copy()


# --------------------------------------------------------------------------------------------
# the general problem (issue 21): every term of docs/problem.md
# --------------------------------------------------------------------------------------------


def _bound_trajectory(b, N: int, c: int, name: str, sign: float) -> np.ndarray | None:
    """None, scalar, (c,) or (N, c) -> (N, c) with +-inf where missing, or None."""
    if b is None:
        return None
    a = np.asarray(b, dtype=float)
    if a.ndim == 0:
        a = np.full((N, c), float(a))
    elif a.shape == (c,):
        a = np.tile(a, (N, 1))
    elif a.shape != (N, c):
        raise ValueError(f"{name} must be a scalar, ({c},) or ({N}, {c}), got {a.shape}")
    return np.where(np.isnan(a), sign * np.inf, a)


def _rows_box(rows: np.ndarray, lo, hi):
    """Inequality rows ``G x <= h`` of ``lo <= rows x <= hi`` (finite entries only)."""
    G, h = [], []
    if hi is not None:
        idx = np.flatnonzero(np.isfinite(hi))
        G.append(rows[idx])
        h.append(hi[idx])
    if lo is not None:
        idx = np.flatnonzero(np.isfinite(lo))
        G.append(-rows[idx])
        h.append(-lo[idx])
    return G, h


def general_cost(
    g, sigma_y, sigma_u, s, Uf, Yf, y_ref, u_ref, u_prev, Q, R, R_delta, lambda_g, lambda_y,
    reg_g, reg_y, lambda_u, reg_u, lambda_s, lambda_proj, Pi=None, extra_cost=None,
) -> dict:  # fmt: skip
    """The general objective (docs/problem.md) evaluated in numpy term by term (loops over k).

    ``sigma_y``/``sigma_u``/``s`` may be None (term absent). ``extra_cost`` is ``(P, q, c)``:
    ``z' P z + q' z + c`` with ``z = [vec(u); vec(y); g]`` (time-major vec). Returns a dict of
    the terms (unweighted regularisers) and ``cost``.
    """
    N, p = y_ref.shape
    m = u_ref.shape[1]
    u = (Uf @ g).reshape(N, m)
    y = (Yf @ g).reshape(N, p)
    t = {"tracking": 0.0, "input": 0.0, "rate": 0.0}
    prev = np.asarray(u_prev, dtype=float)
    for k in range(N):
        ey, eu, du = y[k] - y_ref[k], u[k] - u_ref[k], u[k] - prev
        t["tracking"] += float(ey @ Q @ ey)
        t["input"] += float(eu @ R @ eu)
        t["rate"] += float(du @ R_delta @ du)
        prev = u[k]
    if reg_g == "l1":
        t["reg_g"] = float(np.sum(np.abs(g)))
    elif reg_g == "l2":
        t["reg_g"] = float(g @ g)
    else:
        e = g - Pi @ g
        t["reg_g"] = float(e @ e)
    t["proj"] = 0.0
    if lambda_proj:
        e = g - Pi @ g
        t["proj"] = float(e @ e)
    norm = {"l1": lambda v: float(np.sum(np.abs(v))), "l2": lambda v: float(v @ v)}
    t["reg_y"] = 0.0 if sigma_y is None else norm[reg_y](np.ravel(sigma_y))
    t["reg_u"] = 0.0 if sigma_u is None else norm[reg_u](np.ravel(sigma_u))
    t["soft"] = 0.0 if s is None else float(np.sum(s))  # s >= 0 is a constraint
    t["extra"] = 0.0
    if extra_cost is not None:
        P, q, c0 = extra_cost
        z = np.concatenate([u.ravel(), y.ravel(), g])
        t["extra"] = float(z @ P @ z + q @ z + c0)
    cost = t["tracking"] + t["input"] + t["rate"] + lambda_g * t["reg_g"]
    cost += lambda_proj * t["proj"] + t["extra"] + lambda_s * t["soft"]
    if sigma_y is not None:
        cost += lambda_y * t["reg_y"]
    if sigma_u is not None:
        cost += lambda_u * t["reg_u"]
    t["cost"] = cost
    return t


def reference_general(
    u_data,
    y_data,
    T_ini: int,
    N: int,
    u_ini,
    y_ini,
    y_ref,
    *,
    Q=100.0,
    R=1.0,
    lambda_g: float = 0.03,
    lambda_y: float | None = 1e4,
    reg_g: str = "l1",
    reg_y: str = "l1",
    u_ref=None,
    u_min=None,
    u_max=None,
    y_min=None,
    y_max=None,
    R_delta=0.0,
    du_min=None,
    du_max=None,
    y_bounds: str = "hard",
    lambda_s: float = 1e4,
    lambda_u: float | None = None,
    reg_u: str = "l1",
    lambda_proj: float = 0.0,
    terminal_steps: int = 0,
    extra_cost=None,
    extra_constraints=None,
    solver: str = "CLARABEL",
    solver_opts: dict | None = None,
) -> dict:
    """The general DeePC problem of issue 21 (docs/problem.md), written from its math, solved
    with cvxpy and certified by the exact active-set polish (:func:`kkt_certificate`).

    Decision ``g``; ``sigma_y`` unless ``lambda_y is None`` (hard past window
    ``Yp g = y_ini``); ``sigma_u`` when ``lambda_u`` is given (``Up g = u_ini + sigma_u``);
    ``s >= 0`` per bounded output entry with ``y_bounds="soft"``::

        J = sum_k |y_k - r_k|_Q^2 + |u_k - u_r,k|_R^2 + |u_k - u_{k-1}|_{R_delta}^2
            + lambda_g reg_g(g) + lambda_proj |(I - Pi) g|^2 + lambda_y reg_y(sigma_y)
            + lambda_u reg_u(sigma_u) + lambda_s sum(s) + extra(z)
        s.t. u_min,k <= u_k <= u_max,k;  y_min,k - s_k <= y_k <= y_max,k + s_k (s = 0: hard);
             du_min <= u_k - u_{k-1} <= du_max;  u_k = u_r,k, y_k = r_k for k >= N - terminal;
             A z + b <= 0  (extra_constraints = (A, b)),

    ``u_{-1}`` the last row of ``u_ini``, ``z = [vec(u); vec(y); g]``, ``extra_cost = (P, q,
    c)`` meaning ``z' P z + q' z + c`` (``P`` symmetric PSD). Bounds are scalars, ``(c,)`` or
    time-varying ``(N, c)``. No 1/2, constants included.

    Returns a dict: ``cost`` (J recomputed in numpy by :func:`general_cost`), ``g``,
    ``sigma_y`` ``(T_ini, p)`` or None, ``sigma_u`` ``(T_ini, m)`` or None, ``s`` ``(N, p)``
    (zeros where unbounded) or None, ``u``, ``y``, ``terms``, ``certified`` (KKT certificate
    to 1e-9), ``solver``, ``attempts``. Raises ``RuntimeError`` when no point can be
    certified and cvxpy did not report "optimal"; ``ValueError`` for bad arguments and when
    cvxpy finds the problem infeasible (message starts with ``"infeasible"``).
    """
    u_data = _as_signal(u_data, "u_data")
    y_data = _as_signal(y_data, "y_data")
    m, p = u_data.shape[1], y_data.shape[1]
    T_ini, N = int(T_ini), int(N)
    Hu, Hy = block_hankel(u_data, T_ini + N), block_hankel(y_data, T_ini + N)
    Up, Uf = Hu[: m * T_ini], Hu[m * T_ini :]
    Yp, Yf = Hy[: p * T_ini], Hy[p * T_ini :]
    Nc = Hu.shape[1]
    u_ini = _window(u_ini, T_ini, m, "u_ini")
    y_ini = _window(y_ini, T_ini, p, "y_ini")
    Qm, Rm, Dm = _weight(Q, p, "Q"), _weight(R, m, "R"), _weight(R_delta, m, "R_delta")
    r = _trajectory(y_ref, N, p, "y_ref")
    ur = _trajectory(u_ref, N, m, "u_ref", default_zero=True)
    umin = _bound_trajectory(u_min, N, m, "u_min", -1.0)
    umax = _bound_trajectory(u_max, N, m, "u_max", +1.0)
    ymin = _bound_trajectory(y_min, N, p, "y_min", -1.0)
    ymax = _bound_trajectory(y_max, N, p, "y_max", +1.0)
    dmin = _bound(du_min, m, "du_min", -1.0)
    dmax = _bound(du_max, m, "du_max", +1.0)
    for lo, hi, name in ((umin, umax, "u"), (ymin, ymax, "y"), (dmin, dmax, "du")):
        _check_bounds(lo, hi, name)
    if y_bounds not in ("hard", "soft"):
        raise ValueError(f"y_bounds must be 'hard' or 'soft', got {y_bounds!r}")
    if reg_g not in ("l1", "l2", "projection") or reg_y not in ("l1", "l2"):
        raise ValueError(f"bad reg_g/reg_y {reg_g!r}/{reg_y!r}")
    if reg_u not in ("l1", "l2"):
        raise ValueError(f"reg_u must be 'l1' or 'l2', got {reg_u!r}")
    k_term = int(terminal_steps)
    if not 0 <= k_term <= N:
        raise ValueError(f"terminal_steps must be in 0..{N}, got {terminal_steps}")
    hard_y = lambda_y is None
    slack_u = lambda_u is not None
    lambda_g, lambda_s, lambda_proj = float(lambda_g), float(lambda_s), float(lambda_proj)
    lam_y = 0.0 if hard_y else float(lambda_y)
    lam_u = float(lambda_u) if slack_u else 0.0

    # soft entries: (k, channel) with a finite bound on either side
    has_bound = np.zeros((N, p), dtype=bool)
    for b in (ymin, ymax):
        if b is not None:
            has_bound |= np.isfinite(b)
    soft = y_bounds == "soft" and bool(has_bound.any())
    soft_idx = np.flatnonzero(has_bound.ravel()) if soft else np.zeros(0, dtype=int)

    ny_s = 0 if hard_y else p * T_ini
    nu_s = m * T_ini if slack_u else 0
    ns = soft_idx.size
    nx = Nc + ny_s + nu_s + ns
    oy, ou, os_ = Nc, Nc + ny_s, Nc + ny_s + nu_s  # offsets in x (g first)

    # selectors: u = Su x, y = Sy x, z = [u; y; g] = Sz x
    Su = np.zeros((N * m, nx))
    Su[:, :Nc] = Uf
    Sy = np.zeros((N * p, nx))
    Sy[:, :Nc] = Yf
    Sg = np.zeros((Nc, nx))
    Sg[:, :Nc] = np.eye(Nc)
    Sz = np.vstack([Su, Sy, Sg])
    # Delta u = Dd u - d0 (u_{-1} = last row of u_ini)
    Dd = np.eye(N * m) - np.eye(N * m, k=-m)
    d0 = np.zeros(N * m)
    d0[:m] = u_ini[-1]

    Pi = Nb = None
    if reg_g == "projection" or lambda_proj > 0:
        Phi = np.vstack([Up, Yp, Uf])
        _, sv, Vt = np.linalg.svd(Phi, full_matrices=True)
        rk = int(np.sum(sv > rank_tolerance(Phi, sv)))
        Pi = Vt[:rk].T @ Vt[:rk]
        Nb = Vt[rk:].T

    # ---- numpy data: min |M x - b|^2 + lin'x + sum w|x| + const, E x = e, G x <= h -------
    Ms, bs = [], []

    def add_rows(F, rows, target):
        Ms.append(F @ rows)
        bs.append(F @ target)

    add_rows(np.kron(np.eye(N), _sqrt_factor(Qm)), Sy, r.ravel())
    add_rows(np.kron(np.eye(N), _sqrt_factor(Rm)), Su, ur.ravel())
    add_rows(np.kron(np.eye(N), _sqrt_factor(Dm)), Dd @ Su, d0)
    if reg_g == "l2":
        add_rows(np.sqrt(lambda_g) * np.eye(Nc), Sg, np.zeros(Nc))
    w_proj = (lambda_g if reg_g == "projection" else 0.0) + lambda_proj
    if w_proj > 0 and Nb.shape[1]:
        add_rows(np.sqrt(w_proj) * Nb.T, Sg, np.zeros(Nc))
    if not hard_y and reg_y == "l2":
        Sel = np.zeros((ny_s, nx))
        Sel[:, oy : oy + ny_s] = np.eye(ny_s)
        add_rows(np.sqrt(lam_y) * np.eye(ny_s), Sel, np.zeros(ny_s))
    if slack_u and reg_u == "l2":
        Sel = np.zeros((nu_s, nx))
        Sel[:, ou : ou + nu_s] = np.eye(nu_s)
        add_rows(np.sqrt(lam_u) * np.eye(nu_s), Sel, np.zeros(nu_s))
    lin = np.zeros(nx)
    const = 0.0
    if extra_cost is not None:
        P, q, c0 = (np.asarray(extra_cost[0], float), np.asarray(extra_cost[1], float),
                    float(extra_cost[2]))  # fmt: skip
        P = _weight(P, Sz.shape[0], "extra_cost P")
        add_rows(_sqrt_factor(P), Sz, np.zeros(Sz.shape[0]))
        lin += Sz.T @ q
        const += c0
    lin[os_:] += lambda_s
    M, bvec = np.vstack(Ms), np.concatenate(bs)
    l1_w = np.zeros(nx)
    if reg_g == "l1":
        l1_w[:Nc] = lambda_g
    if not hard_y and reg_y == "l1":
        l1_w[oy : oy + ny_s] = lam_y
    if slack_u and reg_u == "l1":
        l1_w[ou : ou + nu_s] = lam_u

    Eu = np.zeros((m * T_ini, nx))
    Eu[:, :Nc] = Up
    if slack_u:
        Eu[:, ou : ou + nu_s] = -np.eye(nu_s)
    Ey = np.zeros((p * T_ini, nx))
    Ey[:, :Nc] = Yp
    if not hard_y:
        Ey[:, oy : oy + ny_s] = -np.eye(ny_s)
    E_blocks, e_blocks = [Eu, Ey], [u_ini.ravel(), y_ini.ravel()]
    if k_term:
        tu = np.arange((N - k_term) * m, N * m)
        ty = np.arange((N - k_term) * p, N * p)
        E_blocks += [Su[tu], Sy[ty]]
        e_blocks += [ur.ravel()[tu], r.ravel()[ty]]
    E, e = np.vstack(E_blocks), np.concatenate(e_blocks)

    G_b, h_b = [], []
    if umin is not None or umax is not None:
        Gs, hs = _rows_box(Su, None if umin is None else umin.ravel(), None if umax is None
                           else umax.ravel())  # fmt: skip
        G_b += Gs
        h_b += hs
    if dmin is not None or dmax is not None:
        lo = None if dmin is None else np.tile(dmin, N) + d0
        hi = None if dmax is None else np.tile(dmax, N) + d0
        Gs, hs = _rows_box(Dd @ Su, lo, hi)
        G_b += Gs
        h_b += hs
    if ymin is not None or ymax is not None:
        Ssoft = np.zeros((N * p, nx))  # s at its (k, channel) entry
        if soft:
            Ssoft[soft_idx, os_ + np.arange(ns)] = 1.0
        if ymax is not None:
            idx = np.flatnonzero(np.isfinite(ymax.ravel()))
            G_b.append((Sy - Ssoft)[idx])
            h_b.append(ymax.ravel()[idx])
        if ymin is not None:
            idx = np.flatnonzero(np.isfinite(ymin.ravel()))
            G_b.append((-Sy - Ssoft)[idx])
            h_b.append(-ymin.ravel()[idx])
        if soft:
            Gs = np.zeros((ns, nx))
            Gs[:, os_:] = -np.eye(ns)
            G_b.append(Gs)
            h_b.append(np.zeros(ns))
    if extra_constraints is not None:
        Ac, bc = (
            np.atleast_2d(np.asarray(extra_constraints[0], float)),
            np.ravel(np.asarray(extra_constraints[1], float)),
        )
        G_b.append(Ac @ Sz)
        h_b.append(-bc)
    G = np.vstack(G_b) if G_b else np.zeros((0, nx))
    h = np.concatenate(h_b) if h_b else np.zeros(0)

    # ---- cvxpy, written from the same math with expressions --------------------------------
    x = cp.Variable(nx, name="x")
    gv = x[:Nc]
    u_e, y_e = Uf @ gv, Yf @ gv
    obj = 0
    cons = []
    for k in range(N):
        uk, yk = u_e[k * m : (k + 1) * m], y_e[k * p : (k + 1) * p]
        uprev = u_ini[-1] if k == 0 else u_e[(k - 1) * m : k * m]
        obj += cp.quad_form(yk - r[k], Qm) + cp.quad_form(uk - ur[k], Rm)
        if np.any(Dm):
            obj += cp.quad_form(uk - uprev, Dm)
        if umin is not None:
            fin = np.isfinite(umin[k])
            if fin.any():
                cons.append(uk[np.flatnonzero(fin)] >= umin[k][fin])
        if umax is not None:
            fin = np.isfinite(umax[k])
            if fin.any():
                cons.append(uk[np.flatnonzero(fin)] <= umax[k][fin])
        for bnd, sign in ((dmin, -1.0), (dmax, 1.0)):
            if bnd is not None:
                fin = np.flatnonzero(np.isfinite(bnd))
                if fin.size:
                    cons.append(sign * (uk - uprev)[fin] <= sign * bnd[fin])
        if k >= N - k_term:
            cons += [uk == ur[k], yk == r[k]]
    if reg_g == "l1":
        obj += lambda_g * cp.norm1(gv)
    elif reg_g == "l2":
        obj += lambda_g * cp.sum_squares(gv)
    if w_proj > 0 and Nb.shape[1]:
        obj += w_proj * cp.sum_squares(Nb.T @ gv)
    sig_y = x[oy : oy + ny_s] if not hard_y else 0.0
    sig_u = x[ou : ou + nu_s] if slack_u else 0.0
    if not hard_y:
        obj += lam_y * (cp.norm1(sig_y) if reg_y == "l1" else cp.sum_squares(sig_y))
    if slack_u:
        obj += lam_u * (cp.norm1(sig_u) if reg_u == "l1" else cp.sum_squares(sig_u))
    cons += [Up @ gv == u_ini.ravel() + sig_u, Yp @ gv == y_ini.ravel() + sig_y]
    y_hi = y_e if not soft else y_e - _scatter(x[os_:], soft_idx, N * p)
    y_lo = y_e if not soft else y_e + _scatter(x[os_:], soft_idx, N * p)
    for bnd, expr, sign in ((ymax, y_hi, 1.0), (ymin, y_lo, -1.0)):
        if bnd is not None:
            fin = np.flatnonzero(np.isfinite(bnd.ravel()))
            if fin.size:
                cons.append(sign * expr[fin] <= sign * bnd.ravel()[fin])
    if soft:
        cons.append(x[os_:] >= 0)
        obj += lambda_s * cp.sum(x[os_:])
    z_e = cp.hstack([u_e, y_e, gv])
    if extra_cost is not None:
        obj += cp.quad_form(z_e, cp.psd_wrap(P)) + q @ z_e + const
    if extra_constraints is not None:
        cons.append(Ac @ z_e + bc <= 0)
    prob = cp.Problem(cp.Minimize(obj), cons)

    def unpack(xv):
        g = xv[:Nc]
        sy = None if hard_y else xv[oy : oy + ny_s]
        su = xv[ou : ou + nu_s] if slack_u else None
        sv_ = xv[os_:] if soft else None
        return g, sy, su, sv_

    def cost_of(xv):
        g, sy, su, sv_ = unpack(xv)
        return general_cost(
            g, sy, su, sv_, Uf, Yf, r, ur, u_ini[-1], Qm, Rm, Dm, lambda_g, lam_y, reg_g,
            reg_y, lam_u, reg_u, lambda_s, lambda_proj, Pi=Pi,
            extra_cost=None if extra_cost is None else (P, q, const),
        )  # fmt: skip

    history, result = [], None
    attempts = [(solver, solver_opts)]
    if solver.upper() == "CLARABEL":
        attempts.append((solver, {**(solver_opts or {}), "dynamic_regularization_enable": False}))
    attempts.append(("PROXQP", dict(PROXQP_OPTIONS)))
    for name, opts in attempts:
        x.value = None
        status = _solve(prob, name, opts, require_optimal=False)
        rec = {"solver": name, "solver_status": status}
        history.append(rec)
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE) and name == attempts[0][0]:
            rec["infeasible"] = True
        if x.value is None:
            continue
        x0 = np.asarray(x.value, dtype=float).copy()
        J0 = cost_of(x0)["cost"]
        # cvxpy's expression and the numpy term-by-term cost are the same function
        if not np.isclose(J0, float(prob.objective.value), rtol=1e-8, atol=1e-10):
            raise RuntimeError(f"numpy cost {J0!r} != cvxpy objective {prob.objective.value!r}")
        # and the QP data give the same value (M, b, lin, l1 weights, constant)
        Jq = float(np.sum((M @ x0 - bvec) ** 2) + lin @ x0 + l1_w @ np.abs(x0) + const)
        if not np.isclose(J0, Jq, rtol=1e-8, atol=1e-10):
            raise RuntimeError(f"numpy cost {J0!r} != QP-data cost {Jq!r}")
        xp, info = _polish_l1_qp(M, bvec, l1_w, E, e, G, h, x0, lin=lin)
        rec["polish"] = info
        if xp is not None:
            result = {"x": xp, "certified": True, "solver": name, "status": status}
            break
        if status == cp.OPTIMAL and result is None:
            result = {"x": x0, "certified": False, "solver": name, "status": status}
    if result is None:
        if any(h_.get("infeasible") for h_ in history):
            raise ValueError(f"infeasible: the reference problem has no solution ({history})")
        raise RuntimeError(f"reference solve not optimal and no KKT certificate: {history}")
    xv = result["x"]
    terms = cost_of(xv)
    g, sy, su, sv_ = unpack(xv)
    s_full = None
    if soft:
        s_full = np.zeros(N * p)
        s_full[soft_idx] = sv_
        s_full = s_full.reshape(N, p)
    return {
        "cost": terms["cost"],
        "terms": terms,
        "g": g,
        "sigma_y": None if sy is None else sy.reshape(T_ini, p),
        "sigma_u": None if su is None else su.reshape(T_ini, m),
        "s": s_full,
        "u": (Uf @ g).reshape(N, m),
        "y": (Yf @ g).reshape(N, p),
        "certified": result["certified"],
        "solver": result["solver"],
        "solver_status": result["status"],
        "attempts": history,
    }


def _scatter(v, idx: np.ndarray, n: int):
    """The length-``n`` cvxpy expression with ``v`` at ``idx`` and 0 elsewhere."""
    S = np.zeros((n, idx.size))
    S[idx, np.arange(idx.size)] = 1.0
    return S @ v
