"""Independent checks of one QP answer: DeePC feasibility, KKT residuals, optimality gap.

:class:`AnswerChecker` holds the constant arrays of the checks (built once per controller);
:meth:`AnswerChecker.check` returns a :class:`Verdict` (an :class:`Outcome`, the status text
users read in ``DeePCSolution.status`` and the figures of ``DeePCSolution.info``). The
optimality gap is form-specific: the form's ``optimality_gap`` calls
:func:`dual_certificate_gap` or :func:`lagrangian_gap` of this module.
"""

from __future__ import annotations

import enum
import inspect
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from .general import TermChecker

__all__ = [
    "Outcome",
    "Verdict",
    "KKTPoint",
    "AnswerChecker",
    "dual_certificate_gap",
    "lagrangian_gap",
    "outcome_of",
]

# the ufuncs' reductions called directly (axis=None: over every element): ndarray.max and
# np.all add a Python frame per call on the step's path
_max, _all = np.maximum.reduce, np.logical_and.reduce

#: round-off of the stationarity residual relative to the gradient's scale (1e3 ulps)
STATIONARITY_ROUNDOFF = 2.2e-13


class Outcome(enum.Enum):
    """What became of one step's answer (``DeePCSolution.outcome``); ``Outcome("solved")``
    is the member of that value."""

    #: certified: passed every check
    SOLVED = "solved"
    #: the solver answered, the answer failed a check (residual, bound, gap)
    INACCURATE = "inaccurate"
    #: the solver reported a failure or returned a non-finite answer
    SOLVER_FAILED = "solver failed"
    #: no certified answer within ``time_limit``
    TIME_LIMIT = "time limit"
    #: no plan meets the window's constraints: a verified Farkas certificate
    #: (:mod:`deepc_casadi.infeasibility`)
    INFEASIBLE = "infeasible"

    @property
    def ok(self) -> bool:
        """True for :attr:`SOLVED`."""
        return self is _SOLVED


# members are looked up by value, ``Outcome("solved")``; Enum's functional API is not used
Outcome.__signature__ = inspect.Signature()
# the members as plain names: an Enum class attribute costs a lookup per step
_SOLVED, _INACCURATE = Outcome.SOLVED, Outcome.INACCURATE
_SOLVER_FAILED, _TIME_LIMIT = Outcome.SOLVER_FAILED, Outcome.TIME_LIMIT
_INFEASIBLE = Outcome.INFEASIBLE


def outcome_of(status: str) -> Outcome:
    """The :class:`Outcome` of a status text written by the controller.

    Parameters
    ----------
    status : str
        ``"solved"``, ``"inaccurate: ..."``, ``"solver: ..."``, ``"time limit of ..."`` or
        ``"infeasible: ..."``.

    Returns
    -------
    Outcome
        The matching outcome; :attr:`Outcome.SOLVER_FAILED` for any other text.
    """
    if status == "solved":
        return _SOLVED
    if status.startswith("inaccurate"):
        return _INACCURATE
    if status.startswith("time limit"):
        return _TIME_LIMIT
    if status.startswith("infeasible"):
        return _INFEASIBLE
    return _SOLVER_FAILED


@dataclass(slots=True)
class Verdict:
    """The checks' decision on one answer.

    Attributes
    ----------
    outcome : Outcome
        The kind of result.
    reason : str
        ``"solved"`` or why not: the text of ``DeePCSolution.status``.
    info : dict
        The figures measured (``eq_residual``, ``bound_violation``, ``dual_residual``,
        ``row_violation``, ``gap``, ``solver_status``).
    """

    outcome: Outcome
    reason: str
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when the answer is certified."""
        return self.outcome is _SOLVED


@dataclass(slots=True)
class KKTPoint:
    """The quantities of one answer that the optimality gaps read (no copies).

    Attributes
    ----------
    x, y, w : ndarray
        Primal point, equality and row multipliers.
    Px, Cx : ndarray
        ``P x`` and ``C x``.
    q, b, lo, hi : ndarray
        The QP vectors.
    rviol : ndarray
        Per row ``max(Cx - hi, lo - Cx)``; ``pviol`` its positive maximum.
    pviol : float
        Largest row violation (0 when feasible).
    stat : ndarray
        Stationarity residual ``Px + q + Aᵀy + Cᵀw``; ``dres`` its scaled maximum.
    dres : float
        Scaled stationarity residual.
    cost : float
        ``J`` of the recovered answer.
    tol : float
        ``check_tol``.
    """

    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    Px: np.ndarray
    Cx: np.ndarray
    q: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    rviol: np.ndarray
    pviol: float
    stat: np.ndarray
    dres: float
    cost: float
    tol: float


class AnswerChecker:
    """Constant arrays of the per-step checks of one controller, and the checks.

    Parameters
    ----------
    form : QPForm
        The controller's QP form (its ``A``, ``C`` and equality count).
    spec : ProblemSpec
        The problem (blocks, bounds).
    u_data, y_data : ndarray
        The data records (the per-channel scales of the checks).
    lo, hi : ndarray
        Row bounds of the QP at any parameter (which sides are finite is constant).
    unit_rows : tuple of ndarray
        ``(rows, cols, coefs)`` of the rows of ``C`` that hold a single variable.
    """

    def __init__(self, form, spec, u_data, y_data, lo, hi, unit_rows) -> None:
        m, p, Ti, N = spec.m, spec.p, spec.T_ini, spec.N
        self.Ad = form.A.toarray()
        self.Ad_abs = np.abs(self.Ad)  # round-off scale of the equality residual
        self.Cd = form.C.toarray()
        self.AdT, self.CdT = self.Ad.T.copy(), self.Cd.T.copy()
        self.unit_rows, self.unit_cols, self.unit_coefs = unit_rows
        self.fin_hi, self.fin_lo = np.isfinite(hi), np.isfinite(lo)
        self.has_eq = form.n_eq > 0
        k1, k2, k3 = m * Ti, (m + p) * Ti, (m + p) * Ti + m * N
        #: where ``Up g``, ``Yp g``, ``Uf g``, ``Yf g`` lie in ``M g``
        self.Msl = (slice(0, k1), slice(k1, k2), slice(k2, k3), slice(k3, k3 + p * N))
        ulo, uhi, ylo, yhi = spec.stacked_bounds()
        self.plan_lo = np.concatenate([ulo, ylo])
        self.plan_hi = np.concatenate([uhi, yhi])
        self.plan_bounded = bool(np.any(np.isfinite(self.plan_lo) | np.isfinite(self.plan_hi)))
        # each row is checked in its channel's own units (data scale)
        scale = max(np.abs(u_data).max(), np.abs(y_data).max(), 1e-300)
        u_sc = np.maximum(np.abs(u_data).max(axis=0), 1e-12 * scale)
        y_sc = np.maximum(np.abs(y_data).max(axis=0), 1e-12 * scale)
        self.eq_scale = np.concatenate([np.tile(u_sc, Ti), np.tile(y_sc, Ti)])
        # a bound far outside the data is met to its own size
        lim = [np.where(np.isfinite(v), np.abs(v), 0.0) for v in (self.plan_lo, self.plan_hi)]
        plan_sc = np.concatenate([np.tile(u_sc, N), np.tile(y_sc, N)])
        self.plan_scale = np.maximum(plan_sc, np.maximum(*lim))
        #: the tracking cost of a plan one data scale off in every entry: check_tol times it
        #: is the smallest |J| a gap is relative to (docs/problem.md, "A gap at J ≈ 0")
        self.cost_scale = N * float(np.diag(spec.Q) @ y_sc**2 + np.diag(spec.R) @ u_sc**2)
        # rows with a missing side (their multiplier must not point at it)
        self.no_hi = np.flatnonzero(~self.fin_hi)
        self.no_lo = np.flatnonzero(~self.fin_lo)
        # the general terms: per-call bounds, soft output bounds, a u_ini slack, the others
        self.bound_params = spec.bound_params
        # the plan entries whose bounds are this call's (all with per_call_bounds) and are
        # checked here (the soft output bounds are a cost)
        lo_mask = np.isfinite(self.plan_lo) | spec.per_call_bounds
        hi_mask = np.isfinite(self.plan_hi) | spec.per_call_bounds
        if spec.y_bounds == "soft":
            self.plan_lo[m * N :], self.plan_hi[m * N :] = -np.inf, np.inf
            lo_mask[m * N :] = hi_mask[m * N :] = False
        self.bound_masks = (lo_mask, hi_mask)
        self.plan_bounded = bool(np.any(lo_mask | hi_mask))
        self.eq_rows = slice(k1 if spec.lambda_u is not None else 0, k2)
        self.terms = None if spec.is_basic() else TermChecker(spec, u_sc, y_sc)
        self.Pd = None
        self._stat_cache: tuple = (None, None)  # (P version, structure)
        self._P_version = None

    def set_hessian(self, Pd: np.ndarray, version: int) -> None:
        """The dense Hessian of the current step and its version tag.

        Parameters
        ----------
        Pd : ndarray
            Dense ``P``.
        version : int
            Changes whenever ``P`` does (caches are keyed on it).
        """
        self.Pd, self._P_version = Pd, version

    def check(self, form, res, Mg, sigma, q, b, lo, hi, cost, polished, params, sl, tol, g=None):
        """Independent checks of one answer, all relative to ``tol``.

        DeePC-level feasibility of ``(g, σ)`` (from ``Mg = [Up; Yp; Uf; Yf] g``), the KKT
        residuals of the QP actually solved, and the optimality gap of ``form``.

        Parameters
        ----------
        form : QPForm
            The form solved (asked for the optimality gap).
        res : BackendResult
            The answer ``(x, y, w)`` and the solver's flag and status.
        Mg, sigma : ndarray
            The recovered products and past-output slack.
        q, b, lo, hi : ndarray
            The step's QP vectors.
        cost : float
            ``J(g, σ)`` of the recovered answer.
        polished : bool
            Whether the answer came from a verified active-set solve.
        params : ndarray
            The step's parameter vector; ``sl`` its slices.
        sl : dict
            ``ProblemSpec.param_slices()``.
        tol : float
            ``check_tol``.
        g : ndarray, optional
            The combination (read by the general terms' checks).

        Returns
        -------
        Verdict
        """
        info = {"solver_status": res.status}
        if self.bound_params:  # a per-call bound may open or close a side
            self.fin_hi, self.fin_lo = np.isfinite(hi), np.isfinite(lo)
            self.no_hi, self.no_lo = np.flatnonzero(~self.fin_hi), np.flatnonzero(~self.fin_lo)
        if not res.ok and not polished:
            # a failed solve is kept only when its active set gives a verified KKT point
            return Verdict(_SOLVER_FAILED, f"solver: {res.status}", info)
        x, y, w = res.x, res.y, res.w
        if not (_all(np.isfinite(x), axis=None) and _all(np.isfinite(Mg), axis=None)):
            return Verdict(_SOLVER_FAILED, "solver: non-finite solution", info)
        reason = self._window_and_bounds(Mg, sigma, params, sl, tol, info)
        if not reason and self.terms is not None:
            reason = self.terms.check(Mg, g, params, sl, tol, info)
        if reason:
            return Verdict(_INACCURATE, reason, info)
        Px = self.Pd @ x
        grad = Px + q
        stat = grad + self.CdT @ w
        if self.has_eq:
            stat += self.AdT @ y
        scale = 1.0 + max(
            _max(np.abs(grad), axis=None, initial=0.0), _max(np.abs(q), axis=None, initial=0.0)
        )
        dres = float(_max(np.abs(stat), axis=None, initial=0.0)) / scale
        info["dual_residual"] = dres
        if dres > tol:
            reason = f"inaccurate: KKT stationarity residual {dres:.2e} above {tol:g}"
            return Verdict(_INACCURATE, reason, info)
        Cx = self.Cd @ x
        # inf - finite stays inf: the rows' violation without masks
        rviol = np.maximum(Cx - hi, lo - Cx)
        pviol = max(0.0, _max(rviol, axis=None, initial=0.0))
        bscale = 1.0 + _max(np.abs(hi[self.fin_hi]), axis=None, initial=0.0)
        info["row_violation"] = float(pviol)
        if pviol > tol * bscale:
            return Verdict(_INACCURATE, f"inaccurate: QP row violation {pviol:.2e}", info)
        # a multiplier on a side without bound is a sign error of the dual
        wrong = max(
            _max(w[self.no_hi], axis=None, initial=0.0) if self.no_hi.size else 0.0,
            _max(-w[self.no_lo], axis=None, initial=0.0) if self.no_lo.size else 0.0,
        )
        if wrong > tol * scale:
            reason = f"inaccurate: multiplier {wrong:.2e} on an unbounded side"
            return Verdict(_INACCURATE, reason, info)
        if not np.isfinite(cost):
            return Verdict(_INACCURATE, "inaccurate: non-finite cost", info)
        pt = KKTPoint(x, y, w, Px, Cx, q, b, lo, hi, rviol, pviol, stat, dres, cost, tol)
        gap = form.optimality_gap(self, pt)
        info["gap"] = float(gap)
        if not (-tol <= gap <= tol):
            reason = f"inaccurate: optimality gap {gap:.2e} above {tol:g}"
            return Verdict(_INACCURATE, reason, info)
        return Verdict(_SOLVED, "solved", info)

    def _window_and_bounds(self, Mg, sigma, prm, sl, tol, info) -> str:
        """The past-window equalities and the plan bounds of the DeePC problem: ``""`` when
        met, otherwise the status text."""
        s_up, s_yp, s_uf, _ = self.Msl
        eq = np.concatenate([Mg[s_up] - prm[sl["u_ini"]], Mg[s_yp] - sigma - prm[sl["y_ini"]]])
        eq_scale = self.eq_scale
        if self.eq_rows.start:  # a u_ini slack: only the y_ini rows are equalities
            eq, eq_scale = eq[self.eq_rows], eq_scale[self.eq_rows]
        eq_res = np.abs(eq).max(initial=0.0)
        info["eq_residual"] = float(eq_res)
        if self.plan_bounded:
            plan = Mg[s_uf.start :]
            p_lo, p_hi = self.plan_lo, self.plan_hi
            if self.bound_params:  # this call's bounds, on the sides the QP has rows for
                lo_m, hi_m = self.bound_masks
                p_lo = np.where(lo_m, np.concatenate([prm[sl["u_lo"]], prm[sl["y_lo"]]]), p_lo)
                p_hi = np.where(hi_m, np.concatenate([prm[sl["u_hi"]], prm[sl["y_hi"]]]), p_hi)
            over = np.maximum(p_lo - plan, plan - p_hi)
            viol = max(0.0, over.max())
        else:
            viol = 0.0
        info["bound_violation"] = float(viol)
        # each row against tol times its channel's data scale, or its window entry's size
        if eq_res > tol * eq_scale.min():
            rhs = np.concatenate([prm[sl["u_ini"]], prm[sl["y_ini"]]])[self.eq_rows]
            scale = np.maximum(eq_scale, np.abs(rhs))
            k = int(np.argmax(np.abs(eq) / scale))
            if abs(eq[k]) > tol * scale[k]:
                return f"inaccurate: equality residual {abs(eq[k]):.2e} above {tol * scale[k]:.1e}"
        if viol > tol * self.plan_scale.min():
            k = int(np.argmax(over / self.plan_scale))
            if over[k] > tol * self.plan_scale[k]:
                atol = tol * self.plan_scale[k]
                return f"inaccurate: bound violated by {over[k]:.2e} (tolerance {atol:.1e})"
        return ""

    def feasible_dual(self, x: np.ndarray, Cx: np.ndarray, rviol: np.ndarray, lo, hi):
        """A feasible ``(ν_f, s)`` near the dual answer ``x``: the gap is taken at ``s·ν_f``.

        ``rviol`` is the rows' violation ``max(Cx - hi, lo - Cx)``. Variables with a row of
        their own (the sign constraints of the bound multipliers, the σ box) are clipped into
        it; the other rows are symmetric boxes, which contain 0, so ``ν_f`` is then scaled by
        the largest ``s <= 1`` that brings every row in. ``s = 0`` (the gap of ν = 0, i.e.
        the cost itself) when that is impossible: a dual with equality rows, or a violated
        row whose bound on that side does not have the sign of the violation.

        Parameters
        ----------
        x, Cx, rviol : ndarray
            The dual answer, its rows and their violation.
        lo, hi : ndarray
            Row bounds.

        Returns
        -------
        xf : ndarray
            ``x`` with its single-variable rows clipped into their bounds.
        s : float
            The scale in ``[0, 1]``.
        """
        if self.has_eq:
            return x, 0.0
        if self.unit_rows.size and rviol[self.unit_rows].max() > 0.0:
            r = self.unit_rows
            x = x.copy()
            x[self.unit_cols] = np.clip(Cx[r], lo[r], hi[r]) / self.unit_coefs
            Cx = self.Cd @ x
        # per row: 1 inside, bound / Cx outside (<= 0 when the bound on that side has the
        # other sign or is 0: no scaling helps); divided only where violated
        ratio = np.ones_like(Cx)
        np.divide(hi, Cx, out=ratio, where=Cx > hi)
        np.divide(lo, Cx, out=ratio, where=Cx < lo)
        s = float(ratio.min())
        return x, s if s > 0.0 else 0.0

    def stationarity_gap(self, stat, x, w, Cx, lo, hi) -> float:
        """What a stationarity residual ``stat = Px + q + Aᵀy + Cᵀw`` adds to the primal gap.

        Weak duality: for every feasible z, J(z) >= L(z), so ``J(x) - J* <= J(x) - min L``,
        which is the complementarity, ``|y·(Ax - b)|`` and ``L(x) - min L = ½ statᵀP⁻¹stat``.
        Variables without curvature (an ℓ1 slack) that a single row bounds take their residual
        into that row's multiplier instead, which changes its complementarity term by an exact
        amount; the rest costs ``½ s_Rᵀ P_RR⁻¹ s_R`` on the block with curvature. Where neither
        applies (a flat variable without a bound row, a multiplier that would point at a
        missing side, or ``P_RR`` without a Cholesky factor) the first-order estimate
        ``2|stat_i||x_i|`` is used.

        Parameters
        ----------
        stat, x, w, Cx : ndarray
            Stationarity residual, primal point, row multipliers and rows.
        lo, hi : ndarray
            Row bounds.

        Returns
        -------
        float
            The absolute bound on the extra cost.
        """
        flat_bounded, rows, coefs, first_order, R, cho = self._stationarity_structure()
        first_order = first_order.copy()
        extra = 0.0
        if flat_bounded.size:
            w_old = w[rows]
            w_new = w_old - stat[flat_bounded] / coefs
            fh, fl = self.fin_hi[rows], self.fin_lo[rows]
            valid = (fh | (w_new <= 0.0)) & (fl | (w_new >= 0.0))
            up = np.where(fh, np.abs(hi[rows] - Cx[rows]), 0.0)
            dn = np.where(fl, np.abs(Cx[rows] - lo[rows]), 0.0)

            def comp(v):
                return np.maximum(v, 0.0) * up + np.maximum(-v, 0.0) * dn

            extra += (comp(w_new) - comp(w_old))[valid].sum()
            first_order[flat_bounded[~valid]] = True
        if cho is not None:
            s_r = stat[R]
            extra += 0.5 * float(s_r @ cho_solve(cho, s_r, check_finite=False))
        return float(extra + 2.0 * (np.abs(stat[first_order]) @ np.abs(x[first_order])))

    def _stationarity_structure(self):
        """Per Hessian version: the flat variables with a single bound row (their rows and
        coefficients), a mask of the variables left to the first-order estimate (flat without
        a bound row; all others when their block has no Cholesky factor), the others and
        that factor (None when it has none)."""
        if self._stat_cache[0] == self._P_version:
            return self._stat_cache[1]
        Pd = self.Pd
        n = Pd.shape[0]
        flat = ~np.any(Pd != 0.0, axis=1)
        row_of = np.full(n, -1)
        coef_of = np.zeros(n)
        # the first single-variable row of each variable
        cols, first = np.unique(self.unit_cols, return_index=True)
        row_of[cols], coef_of[cols] = self.unit_rows[first], self.unit_coefs[first]
        flat_bounded = np.flatnonzero(flat & (row_of >= 0))
        first_order = flat & (row_of < 0)
        R = np.flatnonzero(~flat)
        cho = None
        if R.size:
            try:
                cho = cho_factor(Pd[np.ix_(R, R)], lower=True, check_finite=False)
            except np.linalg.LinAlgError:
                first_order[R] = True
        out = (flat_bounded, row_of[flat_bounded], coef_of[flat_bounded], first_order, R, cho)
        self._stat_cache = (self._P_version, out)
        return out


def dual_certificate_gap(chk: AnswerChecker, pt: KKTPoint) -> float:
    """Relative gap of a dual answer: ``J(g)`` minus the dual bound ``-ψ*(ν)``.

    The bound holds only at a feasible ν, so ν is first scaled into the feasible set
    (:meth:`AnswerChecker.feasible_dual`), which makes the bound rigorous.

    Parameters
    ----------
    chk : AnswerChecker
        The checker (constant arrays, Hessian).
    pt : KKTPoint
        The answer.

    Returns
    -------
    float
        ``(J(g) - dual bound) / max(|J(g)|, check_tol·cost_scale)``.
    """
    x, cost = pt.x, pt.cost
    if pt.pviol == 0.0:
        xf, s = x, 1.0
    else:
        xf, s = chk.feasible_dual(x, pt.Cx, pt.rviol, pt.lo, pt.hi)
    Pxf = pt.Px if xf is x else chk.Pd @ xf
    floor = pt.tol * chk.cost_scale
    return (cost + 0.5 * s * s * (xf @ Pxf) + s * (pt.q @ xf)) / max(abs(cost), floor, 1e-300)


def lagrangian_gap(chk: AnswerChecker, pt: KKTPoint) -> float:
    """Relative Lagrangian gap of a primal answer whose stationarity was checked.

    The complementarity of the inequality rows, plus ``|y·(Ax - b)|`` (what an equality
    residual costs), plus what the stationarity residual can still hide
    (:meth:`AnswerChecker.stationarity_gap`, above round-off only); measured against the
    cost, or against the round-off of the equality term where that is larger.

    Parameters
    ----------
    chk : AnswerChecker
        The checker (constant arrays, Hessian).
    pt : KKTPoint
        The answer.

    Returns
    -------
    float
        The gap relative to ``max(|J|, check_tol·cost_scale)``.
    """
    x, y, w, Cx, lo, hi, b = pt.x, pt.y, pt.w, pt.Cx, pt.lo, pt.hi, pt.b
    fh, fl = chk.fin_hi, chk.fin_lo
    comp = np.maximum(w[fh], 0.0) @ np.abs(hi[fh] - Cx[fh]) + np.maximum(-w[fl], 0.0) @ np.abs(
        Cx[fl] - lo[fl]
    )
    if chk.has_eq:
        comp += abs(y @ (chk.Ad @ x - b))
    if pt.dres > STATIONARITY_ROUNDOFF:
        comp += chk.stationarity_gap(pt.stat, x, w, Cx, lo, hi)
    cost, tol = pt.cost, pt.tol
    floor = tol * chk.cost_scale
    gap = comp / max(abs(cost), floor, 1e-300)
    if gap > tol and chk.has_eq:  # the round-off floor matters only for a failing gap
        ulps = np.abs(y) @ (chk.Ad_abs @ np.abs(x) + np.abs(b))
        gap = comp / max(abs(cost), floor, STATIONARITY_ROUNDOFF * ulps / tol, 1e-300)
    return gap
