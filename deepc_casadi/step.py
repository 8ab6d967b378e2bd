"""One control step's answer: solver attempts, polish, recovery through the form, checks.

:class:`Stepper` owns what the step keeps between calls (the backends and their warm starts,
the Hessian and its version, the polisher's factorizations, the last active set) and runs
:meth:`Stepper.run` on the QP data of a step: the previous active set, the primary solver,
its polish, the checks (:mod:`deepc_casadi.checks`), then the fallback solver, all within the
step's time budget. :class:`~deepc_casadi.DeePC` fills the parameters and builds the
solution around it.
"""

from __future__ import annotations

import time

import numpy as np

from . import clock
from .backends import BackendResult
from .checks import AnswerChecker, Outcome, Verdict
from .infeasibility import FarkasCertifier
from .polish import ActiveSetPolisher
from .problem import DeePCCost, symbol_for
from .solution import Attempt, Certified, DeePCSolution
from .tiny import TINY_WINDOW, L1Limit, window_scale

__all__ = ["Stepper", "REUSED", "TINY"]

# the ufuncs' reductions called directly (axis=None: over every element): ndarray.max and
# np.all add a Python frame per call on the step's path
_all = np.logical_and.reduce

#: ``info["solver"]`` of a step answered by the KKT solve of the previous active set
REUSED = "reused active set"
#: the reused active set is repaired only when its KKT point moves at most this fraction of
#: its rows: a set moving by dozens of rows (noisy closed loops) seldom settles in a few
#: steps, and each costs a factorization of a KKT matrix of hundreds of rows
REPAIR_MAX_MOVE = 0.1
#: ``info["solver"]`` of a tiny window answered from the active set of its ℓ1 limit
TINY = "ℓ1 limit of a tiny window"


class Stepper:
    """The per-step machinery of one controller.

    Parameters
    ----------
    form : QPForm
        The QP form.
    settings : SolverSettings
        The controller's settings (shared: changes apply from the next step).
    params : ndarray
        The parameter buffer the QP data are evaluated at; ``sl`` its slices.
    sl : dict
        Parameter slices.
    P : scipy.sparse.csc_matrix
        The Hessian, whose varying nonzeros the controller writes each step.
    backends : list
        ``[backend, P version seen]`` pairs, primary first, set up on the QP.
    lo, hi : ndarray
        Row bounds of the QP at any parameter (which sides are finite).
    u_data, y_data : ndarray
        The data (the checks' per-channel scales).
    fallback_solver : str or None
        Name reported in ``info["fallback_solver"]``.
    """

    def __init__(
        self, form, settings, params, sl, P, backends, lo, hi, u_data, y_data, fallback_solver
    ):
        self.form, self.spec, self.settings = form, form.spec, settings
        self._params, self._sl = params, sl
        self.backends = backends
        self.fallback_solver = fallback_solver
        self._P = P
        self._P_last = P.data.copy()
        self._P_version = 0
        self._Pd = P.toarray()  # dense for the polish and the checks (small forms)
        Cc = form.C.tocsr()
        single = np.flatnonzero(np.diff(Cc.indptr) == 1)
        unit_rows = (single, Cc.indices[Cc.indptr[single]], Cc.data[Cc.indptr[single]])
        self.checker = AnswerChecker(form, form.spec, u_data, y_data, lo, hi, unit_rows)
        self.checker.set_hessian(self._Pd, self._P_version)
        self.polisher = ActiveSetPolisher(self.checker.Ad, self.checker.Cd, unit_rows)
        self._cost = DeePCCost(form.spec)
        self.farkas = FarkasCertifier(form.spec)
        self._channel_scales = tuple(
            np.maximum(np.abs(d).max(axis=0), 1e-300) for d in (u_data, y_data)
        )
        self._deadline = None  # clock.now() deadline of the current step, or None
        self._farkas_tried = False  # this step's infeasibility certificate was searched
        self._small = False  # this step's past window is tiny (deepc_casadi/tiny.py)
        self._l1_limit = L1Limit()  # its LP, one HiGHS model kept between steps
        #: the last certified answer (for the sensitivities), None after a failed step
        self.last: Certified | None = None
        self._data_jac, self._data_jac_cache = None, (None, None)
        self._u_sl = (sl["u_lo"], sl["u_hi"]) if self.spec.bound_params else None
        fin_u = np.isfinite(self.spec.u_min) | np.isfinite(self.spec.u_max)
        self._bounded_u = bool(np.any(fin_u)) or self.spec.per_call_bounds
        # the backends were just set up: a reset would change their first start
        self._active, self._reuse_misses, self._step = None, 0, 0
        self._repair_misses = 0  # failed repairs of the reused active set in a row

    def reset(self) -> None:
        """Forget the active set, the reuse pacing, the solvers' warm starts and the ℓ1 limit's
        model."""
        # the step counter paces the active-set retries: a run must not depend on earlier ones
        self._active, self._reuse_misses, self._step = None, 0, 0
        self._repair_misses = 0
        self.polisher.reset()
        self._l1_limit.reset()
        for backend, _ in self.backends:
            backend.reset()

    def set_deadline(self, deadline: float | None) -> None:
        """The ``clock.now()`` time at which this step's budget is spent (None: no budget).

        Parameters
        ----------
        deadline : float or None
            The deadline.
        """
        if deadline is not None or self._deadline is not None:
            for backend, _ in self.backends:
                backend.set_deadline(deadline)
        self._deadline = deadline

    def run(self, q, b, lo, hi, times: dict, limit: float | None) -> Attempt:
        """Answer one step whose QP data are ``(P, q, b, lo, hi)``.

        Parameters
        ----------
        q, b, lo, hi : ndarray
            The step's QP vectors (``P`` was written in place).
        times : dict
            Seconds per phase, added to.
        limit : float or None
            The time budget (for the status text).

        Returns
        -------
        Attempt
            The answer kept: the primary's, or the fallback's when the primary failed.
        """
        var = self.form.P_var
        if var.size and not np.array_equal(self._P.data[var], self._P_last[var]):
            self._P_last[var] = self._P.data[var]
            self._Pd = self._P.toarray()
            self._P_version += 1
            self.checker.set_hessian(self._Pd, self._P_version)
        self._farkas_tried = False
        self._small = self.spec.reg_g == "l1" and (  # the ℓ1 limit exists for ℓ1 only
            window_scale(self._params, self._sl, *self._channel_scales) <= TINY_WINDOW
        )
        att = self._attempt(0, q, b, lo, hi, times)
        self.last = None
        if att.verdict.ok:  # the common case: one test
            self._remember(att, q, b, lo, hi)
            return att
        if att.verdict.outcome is Outcome.INFEASIBLE:
            pass  # a verified certificate: no second opinion
        elif att.stopped_late:
            self._time_out(att, limit)  # the budget is spent: no second opinion
        elif len(self.backends) > 1:
            first = att.verdict
            fallback, res = self.backends[1][0], att.res
            if getattr(fallback, "active_set", False) and (
                _all(np.isfinite(res.x), axis=None) and _all(np.isfinite(res.w), axis=None)
            ):
                # an active-set fallback finishes a near-optimal first answer in a few steps,
                # where its cold start can stop short on an ill-conditioned window
                fallback.warm_start(res.x, res.y, res.w)
            att = self._attempt(1, q, b, lo, hi, times)
            att.verdict.info["primary"] = {"status": first.reason, **first.info}
            att.verdict.info["fallback_solver"] = self.fallback_solver
            if not att.verdict.ok and att.stopped_late:
                self._time_out(att, limit)  # the fallback ran out of what was left
        infeasible = att.verdict.outcome is Outcome.INFEASIBLE
        if not (self._small or att.verdict.ok or att.stopped_late or infeasible):
            att = self._tiny_window(att, q, b, lo, hi, times) or att
        if not (att.verdict.ok or att.stopped_late or infeasible or self._farkas_tried):
            # every solver failed: the phase-1 least squares tells an infeasible window apart
            self._infeasible(att, times)
        if att.verdict.ok:
            self._remember(att, q, b, lo, hi)
        else:
            self._active = None
        return att

    def _tiny_window(self, att: Attempt, q, b, lo, hi, times: dict) -> Attempt | None:
        """An answer from the active set of the window's ℓ1 limit (:mod:`.tiny`: tiny past
        windows, and small ``g`` such as a plant at rest told to move), when it is
        certified; None otherwise."""
        prm, sl = self._params, self._sl
        if self.spec.reg_g != "l1" or self._late():
            return None
        t0 = time.perf_counter()
        limit = self._l1_limit(self.spec, prm, sl)
        guess = None
        if limit is not None:
            g, g_side, sigma_side = limit
            guess = self.form.active_set_of(g_side, sigma_side, self.form.M @ g, lo, hi)
        pol = None
        if guess is not None:
            pol = self.polisher.from_guess(self._Pd, q, b, lo, hi, self._P_version, guess)
        times["l1_limit"] = times.get("l1_limit", 0.0) + time.perf_counter() - t0
        if pol is None:
            return None
        res = BackendResult(*pol, True, "active set of the window's ℓ1 limit")
        new = self._evaluate(res, q, b, lo, hi, True, times)
        if not new.verdict.ok:
            return None
        info = new.verdict.info
        info.update(polished=True, solver=TINY, solver_time=time.perf_counter() - t0)
        if att is not None:
            info["primary"] = {"status": att.verdict.reason, **att.verdict.info}
        return new

    def _infeasible(self, att: Attempt, times: dict) -> bool:
        """Try to certify the window infeasible (the solver's ray, else the phase 1); on
        success ``att.verdict`` becomes :attr:`Outcome.INFEASIBLE` (and True is returned)."""
        t0 = time.perf_counter()
        u_ini, tol = self._params[self._sl["u_ini"]], self.settings.check_tol
        res, cert, farkas = att.res, None, self.farkas
        if self.spec.bound_params:  # this call's bounds, not the constructor's
            farkas = FarkasCertifier(self.spec, self.spec.plan_bounds(self._params))
        if res.no_optimum and np.isfinite(res.x).all():
            cand = self.form.farkas_candidate(res.x)
            if cand is not None:
                cert = farkas.check(*cand, u_ini, tol, "solver's ray")
        if cert is None:
            cert = farkas.phase1(u_ini, tol)
        times["infeasibility"] = times.get("infeasibility", 0.0) + time.perf_counter() - t0
        self._farkas_tried = True
        if cert is not None:
            info = att.verdict.info
            info.update(farkas_radius=cert.radius, farkas_residual=cert.residual)
            att.verdict = Verdict(Outcome.INFEASIBLE, cert.status(), info)
        return cert is not None

    def _attempt(self, k: int, q, b, lo, hi, times: dict) -> Attempt:
        """Solve with backend ``k`` (0 primary, 1 fallback), polish, recover, check."""
        backend, seen = self.backends[k]
        self._step += k == 0
        if k == 0:
            reused = self._reuse(backend, q, b, lo, hi, times)
            if reused is not None:
                return reused
            if self._small:
                # the solvers' absolute tolerances are of a tiny window's own size: its ℓ1
                # limit first (docs/performance.md, "Figures behind the code")
                limit = self._tiny_window(None, q, b, lo, hi, times)
                if limit is not None:
                    return limit
        t0 = time.perf_counter()
        res = backend.solve(self._P, seen != self._P_version, q, b, lo, hi)
        t_solver = time.perf_counter() - t0
        times["solver"] += t_solver
        self.backends[k][1] = self._P_version
        if res.no_optimum and not res.ok and not self._farkas_tried and not self._late():
            # the solver says there is no optimum: verified, that is the answer (no polish,
            # no fallback); a claim that does not verify goes the usual way
            att = self._evaluate(res, q, b, lo, hi, False, times)
            if self._infeasible(att, times):
                att.verdict.info.update(polished=False, solver=backend.name, solver_time=t_solver)
                return att
        raw = (res.x, res.y, res.w)
        polished = False
        pol = self.settings.polish
        if pol == "always" or (pol == "auto" and self.spec.reg_y == "l1"):
            # an ℓ1 slack's raw σ ≈ 1e-13 instead of 0 is a visible cost error at λ_y
            polished = self._polish(res, q, b, lo, hi, times)
        att = self._evaluate(res, q, b, lo, hi, polished, times)
        if (
            not att.verdict.ok
            and pol == "auto"
            and not polished
            and self._polish(res, q, b, lo, hi, times)
        ):
            # the answer as returned failed a check: its active-set solution may not
            second = self._evaluate(res, q, b, lo, hi, True, times)
            if second.verdict.ok:
                att, polished = second, True
            else:
                res.x, res.y, res.w = raw
        if not att.verdict.ok and hasattr(backend, "refine"):
            # a solver's own second, tighter pass (DAQP's proximal iterations), asked only
            # for an answer that failed (it keeps the step's deadline itself)
            t1 = time.perf_counter()
            res2 = backend.refine()
            t_solver += time.perf_counter() - t1
            times["solver"] += time.perf_counter() - t1
            if res2 is not None and res2.ok:
                done = pol != "never" and self._polish(res2, q, b, lo, hi, times)
                second = self._evaluate(res2, q, b, lo, hi, done, times)
                if second.verdict.ok:
                    att, polished = second, done
        att.verdict.info.update(polished=polished, solver=backend.name, solver_time=t_solver)
        # decided once, here: a solver that stopped just before the deadline is not reset
        # and then reported late
        ok = att.verdict.ok
        att.stopped_late = not ok and self._late()
        if not ok and not att.stopped_late:
            # a wrong answer must not seed the next one; one stopped by the time limit keeps
            # its warm start (a reset would make the next step a full, slow solve)
            backend.reset()
        return att

    def _reuse(self, backend, q, b, lo, hi, times: dict) -> Attempt | None:
        """The previous solved step's active set, when its KKT point passes every check."""
        st = self.settings
        # a tiny window's step is answered by its ℓ1 limit before the solver: no prediction
        # for the row screening to use, so the reuse is paced as for any other solver
        predicts = getattr(backend, "uses_prediction", False) and not self._small
        if not (
            st.reuse_active_set
            and self._active is not None
            and st.polish != "never"
            # after a few misses in a row (an active set that moves every step) try only every
            # few steps (a miss costs a KKT solve); the row screening learns from a miss
            and (
                self._reuse_misses < st.reuse_max_misses
                or self._step % st.reuse_retry_every == 0
                or predicts
            )
        ):
            return None
        t0 = time.perf_counter()
        # paced like the reuse itself: a set that moves by dozens of rows seldom settles
        paced = self._repair_misses >= st.reuse_max_misses
        steps = 0 if paced and self._step % st.reuse_retry_every else st.reuse_repair_steps
        pol = self.polisher.from_guess(
            self._Pd, q, b, lo, hi, self._P_version, self._active, steps, REPAIR_MAX_MOVE
        )
        t_kkt = time.perf_counter() - t0
        times["kkt_reuse"] += t_kkt
        if pol is not None:
            res = BackendResult(pol[0], pol[1], pol[2], True, "active set of the last step")
            att = self._evaluate(res, q, b, lo, hi, True, times)
            if att.verdict.ok:
                self._reuse_misses = self._repair_misses = 0
                att.verdict.info.update(polished=True, solver=REUSED, solver_time=t_kkt)
                return att
        self._repair_misses += steps > 0
        self._reuse_misses += 1
        if predicts and self.polisher.last_point is not None:
            backend.predict(*self.polisher.last_point)
        return None

    def _late(self) -> bool:
        """Whether this step's time budget is spent."""
        return self._deadline is not None and clock.now() > self._deadline

    def _time_out(self, att: Attempt, limit: float) -> None:
        v = att.verdict
        reason = f"time limit of {limit:g} s reached: {v.reason}"
        att.verdict = Verdict(Outcome.TIME_LIMIT, reason, v.info)

    def _polish(self, res, q, b, lo, hi, times: dict) -> bool:
        if not _all(np.isfinite(res.x), axis=None):
            return False
        t0 = time.perf_counter()
        # with a budget and a failed answer: no polish once it is spent, nor on a degenerate
        # active set (its regularized LU can cost several budgets for a point seldom verified)
        if not res.ok and self._deadline is not None:
            if self._late() or self.polisher.degenerate(
                self.polisher.active_sets(res.w, lo, hi), res.x.size
            ):
                times["polish"] += time.perf_counter() - t0
                return False
        # the extra active-set steps only while a budget lasts (each one a KKT factorization)
        repair = True if self._deadline is None else (lambda: not self._late())
        pol = self.polisher(self._Pd, q, b, lo, hi, res.x, res.w, self._P_version, repair=repair)
        times["polish"] += time.perf_counter() - t0
        if pol is None:
            return False
        res.x, res.y, res.w = pol
        return True

    def _evaluate(self, res, q, b, lo, hi, polished, times: dict) -> Attempt:
        """Recover ``(g, σ)`` through the form, the DeePC cost and the checks."""
        t0 = time.perf_counter()
        prm, sl = self._params, self._sl
        Mg, g, sigma = self.form.recover(res.x, res.w, prm, sl)
        cost = self._cost(Mg, g, sigma, prm, sl)
        verdict = self.checker.check(
            self.form,
            res,
            Mg,
            sigma,
            q,
            b,
            lo,
            hi,
            cost,
            polished,
            prm,
            sl,
            self.settings.check_tol,
            g,
        )
        times["checks"] += time.perf_counter() - t0
        return Attempt(res, Mg, g, sigma, cost, verdict)

    def _remember(self, att: Attempt, q, b, lo, hi) -> None:
        """Keep a certified answer: for :meth:`sensitivity`, the next step's active-set reuse
        and the row screening's next working set."""
        res, info = att.res, att.verdict.info
        self.last = Certified(
            res.x.copy(),
            res.w.copy(),
            q.copy(),
            b.copy(),
            lo.copy(),
            hi.copy(),
            self._params.copy(),
            bool(info.get("polished")),
            info.get("solver", ""),
        )
        self._active = self.polisher.active_sets(res.w, lo, hi)
        primary = self.backends[0][0]
        # answered without the screening, or its failed answer rescued by the polish
        not_its_answer = "fallback_solver" in info or info.get("solver") in (REUSED, TINY)
        not_its_answer = not_its_answer or not res.ok
        if not_its_answer and getattr(primary, "uses_prediction", False):
            # the row screening builds its next working set around the latest solution
            primary.warm_start(res.x, res.y, res.w)

    def _data_jacobian(self, prm: np.ndarray) -> np.ndarray:
        """``∂(P_var, q, b, l, u)/∂p`` at ``prm`` (cached per ``(λ_g, λ_y)``: the data are
        affine in the online data)."""
        if self._data_jac is None:
            import casadi as ca

            # the evaluated function: for large affine data its Jacobian is the constant table
            psym = symbol_for(self.form.eval_fn)
            out = self.form.eval_fn(psym)
            self._data_jac = ca.Function("deepc_qp_data_jac", [psym], [ca.jacobian(out, psym)])
        key = (float(prm[self._sl["lambda_g"]][0]), float(prm[self._sl["lambda_y"]][0]))
        if "extra" in self._sl:  # the user terms' data may be nonlinear in their parameters
            key += tuple(prm[self._sl["extra"]])
        if self._data_jac_cache[0] != key:
            self._data_jac_cache = (key, self._data_jac(prm).full())
        return self._data_jac_cache[1]

    def sensitivity(self) -> dict:
        """Derivatives of the last certified plan (:meth:`DeePC.sensitivity`).

        Returns
        -------
        dict
            ``"u"``, ``"y"``, ``"g"`` Jacobians and the parameter ``"slices"``.

        Raises
        ------
        RuntimeError
            Without a certified last answer, or when its active set does not verify.
        """
        if self.last is None:
            raise RuntimeError("sensitivity() needs a preceding solve() with status 'solved'")
        c = self.last
        x, w, q, b, lo, hi, prm, solver = c.x, c.w, c.q, c.b, c.lo, c.hi, c.params, c.solver
        polished = c.polished
        if not polished:
            pol = self.polisher(self._Pd, q, b, lo, hi, x, w, self._P_version)
            if pol is None:
                raise RuntimeError(
                    "sensitivity() needs the exact active set of the last solution, but the "
                    f"answer of {solver or 'the solver'} was certified without one (its "
                    f"active-set polish did not verify: {self.polisher.last_reason}); "
                    "interior-point solvers such as clarabel leave multipliers on nearly "
                    "every row: use proxqp, daqp or osqp"
                )
            x, _, w = pol
        J = self._data_jacobian(prm)
        s, n, k = self.form.out_slices, self.form.n, self.form.P_var
        # d(P z)/dp from the varying nonzeros of P
        Pc = self._P
        cols = np.repeat(np.arange(n), np.diff(Pc.indptr))
        dPz = np.zeros((n, J.shape[1]))
        if k.size:
            np.add.at(dPz, Pc.indices[k], x[cols[k], None] * J[s["P"]])
        up, dn = self.polisher.active_sets(w, lo, hi)
        rhs = np.vstack([-(dPz + J[s["q"]]), J[s["b"]], J[s["u"]][up], J[s["l"]][dn]])
        dx, _, dw = self.polisher.kkt_solve(self._Pd, w, lo, hi, rhs, self._P_version)
        dg = self.form.g_sensitivity(dx, dw)
        return {"u": self.spec.Uf @ dg, "y": self.spec.Yf @ dg, "g": dg, "slices": self._sl}

    def input_bounds(self, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The input bounds of the current parameters (per-call where they are parameters).

        Parameters
        ----------
        k : int, optional
            One step of the horizon (``(m,)`` arrays); None: all, ``(N, m)``. Constant
            bounds are returned as the per-channel ``(m,)`` arrays either way.

        Returns
        -------
        lo, hi : ndarray
        """
        spec = self.spec
        if self._u_sl is None:  # constant bounds: the fast path's per-step cost unchanged
            return spec.u_min, spec.u_max
        prm, (s_lo, s_hi) = self._params, self._u_sl
        lo, hi = prm[s_lo].reshape(spec.N, spec.m), prm[s_hi].reshape(spec.N, spec.m)
        return (lo, hi) if k is None else (lo[k], hi[k])

    def solution(self, att: Attempt, lam_g, lam_y, t0, times, limit) -> DeePCSolution:
        """The :class:`DeePCSolution` of an answer.

        Parameters
        ----------
        att : Attempt
            The answer kept.
        lam_g, lam_y : float
            The weights used.
        t0 : float
            ``clock.now()`` at the start of the step.
        times : dict
            Seconds per phase.
        limit : float or None
            The time budget.

        Returns
        -------
        DeePCSolution
        """
        spec, chk = self.spec, self.checker
        N = spec.N
        u_plan = att.Mg[chk.Msl[2]].reshape(N, spec.m)
        if self._bounded_u:
            # the checks allow a violation of check_tol·(channel's max|data|); an actuator none
            u_plan = np.clip(u_plan, *self.input_bounds())
        v = att.verdict
        sol = DeePCSolution(
            u=u_plan,
            y=att.Mg[chk.Msl[3]].reshape(N, spec.p),
            g=att.g,
            sigma_y=np.asarray(att.sigma).reshape(spec.T_ini, spec.p),
            cost=float(att.cost),
            status=v.reason,
            solve_time=clock.now() - t0,
            lambda_g=lam_g,
            lambda_y=lam_y,
            iterations=att.res.iterations,
            info=v.info,
        )
        v.info["times"] = times
        if limit is not None:
            v.info["over_time_limit"] = sol.solve_time > limit
        return sol
