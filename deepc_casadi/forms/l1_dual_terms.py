"""The Fenchel dual of the ℓ1-regularized problem with the general terms.

The general terms (input-rate weight and limits, soft output bounds, a ``u_ini`` slack, a
hard past window, terminal steps, per-call bounds, ``lambda_proj``, user costs and
constraints) keep the
structure of :class:`~deepc_casadi.forms.l1_dual.L1Dual`: a dual of about ``(m+p)·L`` plus
one variable per bound row, whose constraint matrix and Hessian are constant, ``λ_g`` moving
only the bounds of the ``|Mᵀν| <= λ_g`` rows. The plan terms' conjugate is written as a sum
``Σ φᵢ*(νᵢ)`` over the pieces ``φ = Σ φᵢ(Fᵢ x)`` of the cost, ``x = [u; y]``: a quadratic
``‖L x - o‖²`` adds a factor ``η`` (``Lᵀη`` to ``ν_x``, ``ηᵀo + ¼‖η‖²`` to the dual cost), a
row ``lo <= F x <= hi`` a multiplier ``μ >= 0`` per finite side (``±Fᵀμ``, ``±μᵀ(hi or lo)``;
at most ``λ_s`` for a soft bound), an equality a free ``κ``. Quadratics of ``g`` itself
(``λ_proj‖Nbᵀg‖²``, a user cost's Hessian) add their factor to ``Mᵀν`` directly; a user
cost's linear part is absorbed into the quadratics' offsets (:func:`_absorption`), its
constant added to the certificate's bound. ``φ* <= Σ φᵢ*`` holds for any
such split, so every feasible point of this dual bounds the optimum from below and its gap
is a certificate (:func:`deepc_casadi.checks.dual_certificate_gap`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..problem import ProblemSpec, QPData, psd_factor, qp_data, row_space_basis, sym_params
from .base import QPForm
from .l1_dual import L1Dual

__all__ = ["L1DualTerms"]

INF = np.inf
#: DAQP's absolute primal tolerance on this form (:meth:`L1DualTerms.solver_options`)
DAQP_PRIMAL_TOL = 1e-13
#: proxqp's initial inequality penalty on this form (as the ℓ1 dual's screened working sets)
PROXQP_MU_IN = 1e-3


def _pow2_scale(norms: np.ndarray) -> np.ndarray:
    """Scale of a dual block from its data rows' norms (as :func:`l1_dual._dual_scaling`):
    the power of 2 nearest the inverse norm where that lies more than 8 times from 1."""
    e = -np.log2(np.where(norms > 0.0, norms, 1.0))
    return np.where(np.abs(e) > 3.0, 2.0 ** np.round(e), 1.0)


def _finite_or_zero(b: ca.MX) -> tuple[ca.MX, ca.MX]:
    """``(b where finite else 0, 1 where finite else 0)`` of per-call bound entries."""
    fin = ca.fabs(b) < INF
    return ca.if_else(fin, b, 0.0), fin


def _independent(E: np.ndarray, rtol: float) -> np.ndarray | None:
    """``T = Uᵣᵀ D`` whose rows ``T E`` are independent and span the rows of ``E`` (``D``
    scales them to unit norm; ``Uᵣ`` the rank-``r`` left singular vectors of ``D E``), or
    None when the rows of ``E`` are independent already."""
    nr = np.linalg.norm(E, axis=1)
    D = 1.0 / np.where(nr > 0, nr, 1.0)
    U, sv, _ = np.linalg.svd(D[:, None] * E, full_matrices=False)
    r = int(np.sum(sv > rtol * sv[0])) if sv.size else 0
    return None if r == E.shape[0] else U[:, :r].T * D


def _x_parts(spec: ProblemSpec) -> list:
    """``(name, F, S)`` of the plan's quadratics ``‖F (S x − o)‖²`` on ``x = [u; y]``:
    ``R`` on ``u``, ``Q`` on ``y``, ``R_delta`` on ``Δu = D u − d0``."""
    N, m, pp = spec.N, spec.m, spec.p
    nu_, ny_ = m * N, pp * N
    Iu = np.hstack([np.eye(nu_), np.zeros((nu_, ny_))])
    Iy = np.hstack([np.zeros((ny_, nu_)), np.eye(ny_)])
    out = [
        ("eta_u", psd_factor(np.kron(np.eye(N), spec.R)), Iu),
        ("eta_y", psd_factor(np.kron(np.eye(N), spec.Q)), Iy),
    ]
    if spec.R_delta is not None and np.any(spec.R_delta):
        D = np.eye(nu_) - np.eye(nu_, k=-m)
        out.append(("eta_du", psd_factor(np.kron(np.eye(N), spec.R_delta)), D @ Iu))
    return out


def _x_factors(spec: ProblemSpec) -> list:
    """``(name, L)`` of the plan's quadratics ``‖L x − o‖²`` (:func:`_x_parts`)."""
    return [(nm, F @ S) for nm, F, S in _x_parts(spec)]


def _plan_pieces(spec: ProblemSpec, par: dict) -> tuple[list, list, list]:
    """The plan terms as pieces of ``x = [u; y]``: quadratics ``(name, L, o)`` for
    ``‖L x - o‖²``; bound sides ``(name, F, b, sign, cap, F_g)`` for ``F x (+ F_g g) <= b``
    (sign +1) or
    ``F x >= b`` (sign -1), ``cap`` the multipliers' upper bound (None: none); equalities
    ``(name, F, value)``."""
    N, m, pp = spec.N, spec.m, spec.p
    nu_, ny_ = m * N, pp * N
    nx = nu_ + ny_
    Iu = np.hstack([np.eye(nu_), np.zeros((nu_, ny_))])
    Iy = np.hstack([np.zeros((ny_, nu_)), np.eye(ny_)])
    zero_prev = ca.DM.zeros((N - 1) * m)
    d0 = ca.vertcat(par["u_ini"][-m:], zero_prev)  # Δu = D u - d0
    D = np.eye(nu_) - np.eye(nu_, k=-m)

    # (name, L, offset): ‖L x - offset‖², L = F·(selection) as in _x_factors
    targets = {"eta_u": par["u_ref"], "eta_y": par["y_ref"], "eta_du": d0}
    quads = [(nm, L @ sel, ca.mtimes(ca.DM(L), targets[nm])) for nm, L, sel in _x_parts(spec)]

    # (name, F, bound expression, sign, cap expression or None, F_g or None): sign +1 an
    # upper side; F_g the rows' part on g itself (user constraints that read g)
    sides = []
    u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
    every = spec.per_call_bounds
    soft = spec.y_bounds == "soft"
    for ch, lo, hi, I_ch, cap in (
        ("u", u_lo, u_hi, Iu, INF),
        ("y", y_lo, y_hi, Iy, spec.lambda_s if soft else INF),
    ):
        for side, const, sign in (("hi", hi, 1.0), ("lo", lo, -1.0)):
            idx = np.arange(const.size) if every else np.flatnonzero(np.isfinite(const))
            if not idx.size:
                continue
            # a side may be absent in a call (a per-call ±inf): its multiplier is then 0
            b, fin = _finite_or_zero(par[f"{ch}_{side}"][idx.tolist()])
            cap_e = ca.if_else(fin, cap, 0.0)
            sides.append((f"mu_{ch}_{side}", I_ch[idx], b, sign, cap_e, None))
    if "du_min/du_max" in spec.general_terms():
        for side, lim, sign in (("hi", spec.du_max, 1.0), ("lo", spec.du_min, -1.0)):
            lim = np.tile(lim, N)
            idx = np.flatnonzero(np.isfinite(lim))
            if idx.size:
                b = ca.DM(lim[idx]) + d0[idx.tolist()]
                sides.append((f"mu_du_{side}", (D @ Iu)[idx], b, 1.0 * sign, None, None))
    ex = spec.extra
    if ex is not None and ex.n_cons:
        # e(x) = J x + e(0) <= 0 with e(0) from the parameters
        pe = par["extra"] if "extra" in par else ca.MX(0, 1)
        nxg = nx + spec.Nc
        xs = ca.SX.sym("x", nxg)
        pes = ca.SX.sym("pe", ex.n_params)
        Jf = ca.Function("Jc", [xs, pes], [ca.jacobian(ex.cons_fn(xs, pes), xs)])
        J = np.asarray(ca.DM(Jf(np.zeros(nxg), ex.defaults)))
        e0 = ex.cons_fn(ca.DM.zeros(nxg), pe)
        # the part on g (a constraint that reads g) enters Mᵀν directly
        sides.append(("mu_extra", J[:, :nx], -e0, 1.0, None, J[:, nx:] if ex.reads_g else None))
    # (name, F, value): F x = value
    eqs = []
    k = spec.terminal_steps
    if k:
        eqs.append(("kappa_u", Iu[(N - k) * m :], par["u_ref"][(N - k) * m :]))
        eqs.append(("kappa_y", Iy[(N - k) * pp :], par["y_ref"][(N - k) * pp :]))
    return quads, sides, eqs


def _null_basis(spec: ProblemSpec) -> np.ndarray:
    """Orthonormal columns spanning ``null(Φ)``, ``Φ = [Up; Yp; Uf]``: ``(I - Π) = Nb Nbᵀ``,
    so ``‖(I - Π) g‖² = ‖Nbᵀ g‖²`` (Π as in :func:`~deepc_casadi.problem.row_space_basis`)."""
    B = row_space_basis(np.vstack([spec.Up, spec.Yp, spec.Uf]), spec.rank_rtol)
    if not B.shape[1]:
        return np.eye(spec.Nc)
    Qc = np.linalg.qr(B, mode="complete")[0]
    return Qc[:, B.shape[1] :]


def _cost_function(spec: ProblemSpec) -> ca.Function:
    """The user cost at ``x = [vec(u); vec(y); g]``: ``(c(x), ∇c(x), ∇²c)`` of ``(x, θ)``."""
    ex = spec.extra
    xs = ca.SX.sym("x", (spec.m + spec.p) * spec.N + spec.Nc)
    ps = ca.SX.sym("pe", ex.n_params)
    c = ex.cost_fn(xs, ps)
    H, grad = ca.hessian(c, xs)
    return ca.Function("user_cost", [xs, ps], [c, grad, H])


def _g_factors(spec: ProblemSpec, Xf: np.ndarray) -> list:
    """The quadratics that read ``g`` as ``(name, K)`` for ``‖K g‖²``: ``λ_proj‖Nbᵀ g‖²`` and
    the user cost's ``½ xᵀ H x`` at ``x = [Xf g; g]`` (its linear part: :func:`_absorption`)."""
    out = []
    if spec.lambda_proj > 0:
        Nb = _null_basis(spec)
        if Nb.shape[1]:
            out.append(("eta_proj", np.sqrt(spec.lambda_proj) * Nb.T))
    ex = spec.extra
    if ex is not None and ex.has_cost:
        nxg = Xf.shape[0] + spec.Nc
        H = np.asarray(ca.DM(_cost_function(spec)(np.zeros(nxg), ex.defaults)[2]))
        L = psd_factor(0.5 * H)
        if L.shape[0]:
            out.append(("eta_cost", L @ np.vstack([Xf, np.eye(spec.Nc)])))
    return out


def _absorption(spec: ProblemSpec) -> dict | None:
    """How the user cost's linear part ``b(θ)ᵀx`` is carried: ``b`` is written as
    ``c = Tᵀb = K_allᵀ a`` (``T = [Xf; I]``, ``K_all`` every quadratic's rows on ``g``), so that
    ``‖K g − o‖² + aᵀK g = ‖K g − (o − a/2)‖² + aᵀo − ¼‖a‖²``: offsets shifted by ``a/2`` and
    a constant. ``{"A": a = A b, "Z": null(K_all)}``, or None without a user cost. Cached on
    ``spec``; ``"ok"`` is False when a sampled ``θ`` leaves ``c`` outside ``range(K_allᵀ)``
    (the form then does not support the problem)."""
    ex = spec.extra
    if ex is None or not ex.has_cost:
        return None
    if "_l1_absorption" in spec.__dict__:
        return spec.__dict__["_l1_absorption"]
    Xf = np.vstack([spec.Uf, spec.Yf])
    K_all = np.vstack([L @ Xf for _, L in _x_factors(spec)] + [K for _, K in _g_factors(spec, Xf)])
    T = np.vstack([Xf, np.eye(spec.Nc)])
    U, sv, Vt = np.linalg.svd(K_all.T, full_matrices=True)
    r = int(np.sum(sv > 1e-12 * sv[0])) if sv.size else 0
    A = (Vt[:r].T / sv[:r]) @ (U[:, :r].T @ T.T)  # pinv(K_allᵀ) Tᵀ
    Z = U[:, r:]  # Zᵀ c = 0 exactly when c lies in range(K_allᵀ)
    f = _cost_function(spec)
    rng = np.random.default_rng(0)
    ok = True
    for k in range(4):
        th = ex.defaults + (rng.normal(size=ex.n_params) * 10.0**k if k else 0.0)
        c = T.T @ np.asarray(f(np.zeros(T.shape[0]), th)[1]).ravel()
        ok &= bool(np.linalg.norm(Z.T @ c) <= 1e-9 * (1.0 + np.linalg.norm(c)))
    out = {"A": A, "Z": Z, "T": T, "ok": ok}
    spec.__dict__["_l1_absorption"] = out
    return out


def _absorb(spec: ProblemSpec, par: dict, pieces: list):
    """Shift the offsets of ``pieces`` (``[name, K, o]`` lists, the order of
    :func:`_absorption`'s ``K_all``) by the user cost's linear part; returns the constant
    ``Σ aᵢᵀoᵢ − ¼‖a‖² + c(0)`` and ``Zᵀ Tᵀ b`` (0 when the linear part is carried exactly),
    expressions of the parameters, and ``c = Tᵀb`` (its scale); None without a user cost."""
    ab = _absorption(spec)
    if ab is None:
        return None
    pe = par["extra"] if "extra" in par else ca.MX(0, 1)
    c0, b = _cost_function(spec)(ca.DM.zeros(ab["T"].shape[0]), pe)[:2]
    a = ca.mtimes(ca.DM(ab["A"]), b)
    const, k = c0 - 0.25 * ca.dot(a, a), 0
    for piece in pieces:
        n = piece[1].shape[0]
        ai = a[k : k + n]
        const += ca.dot(ai, piece[2])
        piece[2] = piece[2] - 0.5 * ai
        k += n
    c = ca.mtimes(ca.DM(ab["T"].T), b)
    return const, ca.mtimes(ca.DM(ab["Z"].T), c), c


def _window_pieces(spec: ProblemSpec, par: dict) -> list:
    """The past window as ``(name, rows E of g, right-hand side)``."""
    # the past window: (name, rows E of g, right-hand side); a hard past window's rows
    # kept independent (exact data make them dependent, which leaves the dual flat
    # directions along which its ν grows and its rows lose their accuracy)
    win = []
    if not spec.hard_window or spec.lambda_u is not None:
        win.append(("nu_up", spec.Up, par["u_ini"]))
    if spec.hard_window:
        E, b = spec.Yp, par["y_ini"]
        if spec.lambda_u is None:
            E, b = np.vstack([spec.Up, spec.Yp]), ca.vertcat(par["u_ini"], par["y_ini"])
        T = _independent(E, spec.rank_rtol)
        win.append(
            ("nu_hard", E if T is None else T @ E, b if T is None else ca.mtimes(ca.DM(T), b))
        )
    else:
        win.append(("nu_yp", spec.Yp, par["y_ini"]))
    return win


def _on_g(side: tuple, Xf: np.ndarray) -> np.ndarray:
    """A side's rows as rows on ``g``: ``F Xf`` plus its own part on ``g``."""
    return side[1] @ Xf + (0.0 if side[5] is None else side[5])


def _reads_g(sides: list) -> bool:
    return any(s[5] is not None for s in sides)


def _dual_variables(blocks: list):
    """``z``, the scaled blocks ``v[name] = d·z[slice]`` (:func:`_pow2_scale` of their data
    rows' norms), ``d`` and the slices, for ``blocks = [(name, size, norms or None)]``."""
    z_slices, d_parts, kz = {}, [], 0
    for nm, n, norms in blocks:
        z_slices[nm] = slice(kz, kz + n)
        kz += n
        d_parts.append(np.ones(n) if norms is None else _pow2_scale(norms))
    d = np.concatenate(d_parts) if d_parts else np.zeros(0)
    z = ca.MX.sym("z", kz)
    v = {nm: z[s] if np.all(d[s] == 1.0) else ca.DM(d[s]) * z[s] for nm, s in z_slices.items()}
    return z, v, d, z_slices


class L1DualTerms(L1Dual):
    """Fenchel dual of ``reg_g = "l1"`` with the general terms.

    Variables ``ν_up``, ``ν_yp`` (past window), ``η`` per quadratic (``R``, ``Q``,
    ``R_delta``; ``λ_proj`` and a user cost on ``g``), ``μ >= 0`` per side of a bound row
    (input and output bounds, rate limits, user constraints) and free ``κ`` for the terminal
    equalities. ``g`` is minus the multiplier of the first ``Nc`` rows ``|Mᵀν| <= λ_g``, as
    in :class:`L1Dual`.

    Parameters
    ----------
    spec : ProblemSpec
        The problem (``reg_g = "l1"``; a user cost's linear part in the range of the
        quadratics' rows, :meth:`supports`).
    """

    kind = "l1_dual_terms"
    label = "Fenchel dual with plan terms"
    description = (
        "ℓ1 dual with the plan terms: the Fenchel dual of the ℓ1-regularized problem with its "
        "input-rate, soft-bound, slack, terminal and per-call-bound terms written as "
        "conjugates of the plans; constant Hessian and constraint matrices, λ_g only in the "
        "bounds -λ_g <= (Mᵀν)_i <= λ_g of the first Nc rows of C (g is minus their "
        "multipliers)."
    )
    export_template = None

    def check_export(self, solver: str) -> None:
        """Refuse ``osqp`` (as :class:`L1Dual`) and a user cost: the dual carries its linear
        part in shifted offsets, and the exported certificate lacks the constant that adds.

        Parameters
        ----------
        solver : str
            The conic plugin of the export.

        Raises
        ------
        ValueError
        """
        super().check_export(solver)
        if self.spec.extra is not None and self.spec.extra.has_cost:
            raise ValueError(
                f"export_c(solver={solver!r}) is refused for reg_g='l1' with an extra_cost: "
                "the dual absorbs the cost's linear part into its offsets, and the exported "
                "step's certificate does not carry the constant this adds (status 6 on the "
                "paper system). Export it with reg_g='l2' or 'projection', or without the "
                "extra_cost (extra_constraints export)."
            )

    @classmethod
    def supports(cls, spec: ProblemSpec) -> bool:
        """``reg_g = "l1"`` with general terms, unless a user cost has a linear part this
        dual cannot carry (outside the range of the quadratics' rows, :func:`_absorption`).

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        bool
        """
        if spec.reg_g != "l1" or spec.is_basic():
            return False
        ab = _absorption(spec)
        return ab is None or ab["ok"]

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
        Ti, m, pp = spec.T_ini, spec.m, spec.p
        nx = (m + pp) * spec.N
        p, par = sym_params(spec)
        Xf = np.vstack([spec.Uf, spec.Yf])  # x = [u; y] = Xf g
        quads, sides, eqs = _plan_pieces(spec, par)
        quads = [list(q) for q in quads]  # [name, L on x, offset]
        gfs = [[nm, K, ca.DM.zeros(K.shape[0])] for nm, K in _g_factors(spec, Xf)]
        absorbed = _absorb(spec, par, quads + gfs)  # the user cost's linear part
        win = _window_pieces(spec, par)
        blocks = [(nm, E.shape[0], np.linalg.norm(E, axis=1)) for nm, E, _ in win]
        blocks += [(q[0], q[1].shape[0], None) for q in quads + gfs]
        blocks += [(s[0], s[1].shape[0], np.linalg.norm(_on_g(s, Xf), axis=1)) for s in sides]
        blocks += [(nm, F.shape[0], np.linalg.norm(F @ Xf, axis=1)) for nm, F, _ in eqs]
        z, v, d, z_slices = _dual_variables(blocks)

        nu_x, nu_g = ca.MX.zeros(nx), ca.MX.zeros(spec.Nc)  # Mᵀν's parts via Xf and on g
        lin = 0
        for nm, _, b in win:
            lin += ca.dot(v[nm], b)
        quad = 0
        on_g = {q[0] for q in gfs}
        for nm, L, o in quads + gfs:
            if nm in on_g:
                nu_g += ca.mtimes(ca.DM(L.T), v[nm])
            else:
                nu_x += ca.mtimes(ca.DM(L.T), v[nm])
            lin += ca.dot(v[nm], o)
            quad += 0.25 * ca.dot(v[nm], v[nm])
        for nm, F, b, sign, _, Fg in sides:
            nu_x += sign * ca.mtimes(ca.DM(F.T), v[nm])
            if Fg is not None:
                nu_g += sign * ca.mtimes(ca.DM(Fg.T), v[nm])
            lin += sign * ca.dot(v[nm], b)
        for nm, F, val in eqs:
            nu_x += ca.mtimes(ca.DM(F.T), v[nm])
            lin += ca.dot(v[nm], val)
        if not spec.hard_window and spec.reg_y == "l2":
            quad += ca.dot(v["nu_yp"], v["nu_yp"]) / (4.0 * par["lambda_y"])
        if spec.lambda_u is not None and spec.reg_u == "l2":
            quad += ca.dot(v["nu_up"], v["nu_up"]) / (4.0 * spec.lambda_u)
        Mt_nu = ca.mtimes(ca.DM(Xf.T), nu_x) + (nu_g if gfs or _reads_g(sides) else 0)
        for nm, E, _ in win:
            Mt_nu += ca.mtimes(ca.DM(E.T), v[nm])
        Nc, lam_g = spec.Nc, par["lambda_g"]
        rows, lo_r, hi_r = [Mt_nu], [-lam_g * ca.DM.ones(Nc)], [lam_g * ca.DM.ones(Nc)]
        if not spec.hard_window and spec.reg_y == "l1":
            rows.append(v["nu_yp"])
            lo_r.append(-par["lambda_y"] * ca.DM.ones(pp * Ti))
            hi_r.append(par["lambda_y"] * ca.DM.ones(pp * Ti))
        if spec.lambda_u is not None and spec.reg_u == "l1":
            rows.append(v["nu_up"])
            lo_r.append(-spec.lambda_u * ca.DM.ones(m * Ti))
            hi_r.append(spec.lambda_u * ca.DM.ones(m * Ti))
        for nm, F, _, _, cap, _ in sides:
            rows.append(v[nm])
            lo_r.append(ca.DM.zeros(F.shape[0]))
            hi_r.append(ca.DM.inf(F.shape[0]) if cap is None else cap)
        self.z_slices = z_slices
        self.extra = {"g_rows": slice(0, Nc), "z_scale": d}
        # the constant of the absorbed linear part and its residual, read by the certificate
        self._absorbed = None if absorbed is None else ca.Function("absorbed", [p], absorbed)
        return qp_data(
            spec,
            z,
            p,
            lin + quad,
            ca.MX(0, 1),
            ca.vertcat(*rows),
            ca.vertcat(*lo_r),
            ca.vertcat(*hi_r),
        )

    def recover(self, x, w, params, sl):
        """``(M g, g, σ)``: ``g`` minus the multipliers of the ``g`` rows; ``σ = 0`` with a
        hard past window (its rows are then checked as equalities). The parameters are kept
        for :meth:`optimality_gap` (the user cost's constant depends on them).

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
        Mg, g, sigma = super().recover(x, w, params, sl)
        self._params_now = params
        if self.spec.hard_window:
            sigma = np.zeros_like(sigma)
        return Mg, g, sigma

    def optimality_gap(self, checker, point) -> float:
        """The duality certificate (:class:`L1Dual`'s), with the constant of the user cost's
        absorbed linear part added to the dual bound; ``inf`` (refused) when this call's
        parameters put that linear part outside what the dual carries.

        Parameters
        ----------
        checker : AnswerChecker
            The controller's checker.
        point : KKTPoint
            The answer.

        Returns
        -------
        float
        """
        gap = super().optimality_gap(checker, point)
        if getattr(self, "_absorbed", None) is None:
            return gap
        const, res, c = (np.asarray(v).ravel() for v in self._absorbed(self._params_now))
        if res.size and np.linalg.norm(res) > 1e-9 * (1.0 + np.linalg.norm(c)):
            return np.inf
        den = max(abs(point.cost), point.tol * checker.cost_scale, 1e-300)
        return gap - float(const[0]) / den

    def solver_options(self, solver: str, given: dict | None) -> dict | None:
        """DAQP with an absolute primal tolerance far below ``λ_g``, proxqp with a smaller
        initial inequality penalty, unless ``given`` sets them.

        The certificate scales ``ν`` into its feasible set and loses the square of the rows'
        relative violation; on exact data with a small ``λ_g`` DAQP's default 1e-9 stopped at
        a vertex whose one extra row was 0.5 % over ``λ_g = 1e-7``. proxqp's default
        ``mu_in`` (0.1) took 3-4 times longer on the paper system (docs/performance.md).

        Parameters
        ----------
        solver : str
            The backend's name.
        given : dict or None
            The user's options.

        Returns
        -------
        dict or None
        """
        own = {"daqp": {"primal_tol": DAQP_PRIMAL_TOL}, "proxqp": {"mu_in": PROXQP_MU_IN}}
        if solver.lower() in own:
            return {**own[solver.lower()], **(given or {})}
        return given

    def screen_rows(self):
        """None: proxqp solves this dual faster on all its rows (docs/performance.md).

        Returns
        -------
        None
        """
        return None

    def check_conic(self, solver: str, differentiable: bool, what: str) -> None:
        """Refuse ``daqp`` and a differentiable ``osqp`` (as :class:`L1Dual`), and ``osqp``
        at all: OSQP's ADMM does not reach :func:`deepc_casadi.to_function`'s tolerances on
        this LP-like dual (docs/problem.md, "The other paths").

        Parameters
        ----------
        solver : str
            The plugin.
        differentiable : bool
            Whether derivatives are asked for.
        what : str
            The caller.

        Raises
        ------
        ValueError
        """
        super().check_conic(solver, differentiable, what)
        if solver == "osqp":
            raise ValueError(
                f"{what}(solver='osqp') does not support reg_g='l1' with general terms (solved "
                "through its Fenchel dual with the plan terms): OSQP's ADMM stalls on that "
                "LP-like QP (on a 1-input test system: its 200000-iteration limit with a primal "
                "residual of 4e-4 and the plan 5e-3 off, where a call with CasADi's error_on_fail "
                "raises 'conic process failed'; where it converged, 2-26 s per call). Use "
                "solver=None (qpoases, exact) or 'proxqp'/'piqp' with differentiable=False."
            )

    def farkas_candidate(self, x):
        """None: the rate and terminal rows are not among the Farkas certifier's rows.

        Parameters
        ----------
        x : ndarray
            The QP's last iterate along the ray.

        Returns
        -------
        None
        """
        return None

    def active_set_of(self, g, sigma, Mg, lo, hi):
        """None: no map from a DeePC point to this dual's active set.

        Parameters
        ----------
        g, sigma, Mg : ndarray
            The DeePC point and ``M g``.
        lo, hi : ndarray
            Row bounds.

        Returns
        -------
        None
        """
        return None

    def refresh(self, spec: ProblemSpec) -> QPForm:
        """This form on new data, built again symbolically (no code generation): the numeric
        update of :class:`L1Dual` knows only the basic dual's rows.

        Parameters
        ----------
        spec : ProblemSpec
            The problem on the new data.

        Returns
        -------
        QPForm
        """
        return QPForm.refresh(self, spec)
