"""The model-based reference of a comparison: MPC with the plant's true matrices.

Same horizon, weights and bounds as the scenario's DeePC controller, and the same
information: at step ``t`` the state is estimated by least squares from the last ``T_ini``
inputs and (noisy) outputs through the true model, then the condensed QP

    min_U  Σ_k ‖y_k − r_k‖²_Q + ‖u_k − u_ref,k‖²_R,   y = Φ x_t + Γ U,
    s.t.   u_min ≤ u_k ≤ u_max,  y_min ≤ y_k ≤ y_max

is solved through qpsolvers. With exact data DeePC is this controller (Coulson et al. 2019),
so the distance of a tuned DeePC to this row is what the data, the noise and λ_g cost.
The object has the few members :func:`deepc_casadi.simulate` uses, so the reference runs
through the same closed loop, noise draws and metrics as every tuner.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ModelMPC", "MPCStep"]


@dataclass
class MPCStep:
    """One step's answer (the members of a DeePC solution that ``simulate`` reads).

    Attributes
    ----------
    u : ndarray (horizon, m)
        Planned inputs.
    y : ndarray (horizon, p)
        Predicted outputs.
    status : str
        ``"solved"`` when the QP answer passed the optimality check, else the reason.
    solve_time : float
        Seconds of the step (estimate, QP, check).
    info : dict
        ``x_hat`` (the state estimate) and the residuals of the check.
    """

    u: np.ndarray
    y: np.ndarray
    status: str
    solve_time: float
    info: dict = field(default_factory=dict)


class ModelMPC:
    """Linear MPC on the true model, a stand-in for :class:`~deepc_casadi.DeePC` in
    :func:`~deepc_casadi.simulate`.

    Parameters
    ----------
    matrices : tuple of ndarray
        ``(A, B, C, D)`` of the plant (``plants.Plant.matrices``).
    spec : ProblemSpec
        The DeePC controller's problem (``ctrl.spec``): its ``T_ini``, ``N``, ``Q``, ``R``
        and bounds are used.
    solver : str
        qpsolvers solver for the constrained QPs (default ``"daqp"``); an unconstrained
        problem is a linear solve.
    tol : float
        Relative tolerance of the optimality check (primal and dual residuals and gap).

    Raises
    ------
    ValueError
        If the matrices do not match the problem's input and output sizes.

    Examples
    --------
    >>> from deepc_casadi.experiments import get_scenario
    >>> sc = get_scenario("gaussian")
    >>> ctrl = sc.make_controller(1)
    >>> mpc = ModelMPC(sc.make_plant().matrices, ctrl.spec)
    >>> u = mpc.make_step([[0.0, 0.0]] * 2, [[0.05, 0.0]] * 2, [[0.0, 0.0]] * 12)
    >>> mpc.last_step_status, u.shape
    ('solved', (2,))
    """

    lambda_g = float("nan")  # no regularizer: simulate records NaN as the run's λ_g

    def __init__(self, matrices, spec, solver: str = "daqp", tol: float = 1e-7) -> None:
        A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in matrices)
        self.m, self.p = int(spec.m), int(spec.p)
        if B.shape[1] != self.m or C.shape[0] != self.p:
            raise ValueError(
                f"matrices: the plant has {B.shape[1]} inputs and {C.shape[0]} outputs, the "
                f"controller {self.m} and {self.p}"
            )
        self.A, self.B, self.C, self.D = A, B, C, D
        self.spec = spec
        self.horizon, self.T_ini = int(spec.N), int(spec.T_ini)
        self.solver, self.tol = solver, float(tol)
        self._Phi, self._Gam = self._condensed(self.horizon)
        # estimation over the past window: y_past = O x_{t-T_ini} + G u_past
        self._O, self._G = self._condensed(self.T_ini)
        self._O_pinv = np.linalg.pinv(self._O)
        # x_t = A^T_ini x_{t-T_ini} + Σ A^(T_ini-1-j) B u_j
        n = A.shape[0]
        Ti = self.T_ini
        self._AT = np.linalg.matrix_power(A, Ti)
        self._AB = np.hstack([np.linalg.matrix_power(A, Ti - 1 - j) @ B for j in range(Ti)])
        N = self.horizon
        self._Qb = np.kron(np.eye(N), np.asarray(spec.Q, float))
        self._Rb = np.kron(np.eye(N), np.asarray(spec.R, float))
        self._lb = np.tile(np.asarray(spec.u_min, float), N)
        self._ub = np.tile(np.asarray(spec.u_max, float), N)
        self._ylo = np.tile(np.asarray(spec.y_min, float), N)
        self._yhi = np.tile(np.asarray(spec.y_max, float), N)
        self._H = self._Gam.T @ self._Qb @ self._Gam + self._Rb
        self._nx = n
        self.last_solution: MPCStep | None = None
        self.last_step_status = ""
        self._plan: np.ndarray | None = None

    def _condensed(self, N: int) -> tuple[np.ndarray, np.ndarray]:
        A, B, C, D = self.A, self.B, self.C, self.D
        n, m, p = A.shape[0], self.m, self.p
        Phi = np.zeros((N * p, n))
        Gam = np.zeros((N * p, N * m))
        Ak = np.eye(n)
        powers = []
        for k in range(N):
            Phi[k * p : (k + 1) * p] = C @ Ak
            powers.append(Ak)
            Ak = A @ Ak
        for k in range(N):
            Gam[k * p : (k + 1) * p, k * m : (k + 1) * m] = D
            for j in range(k):
                Gam[k * p : (k + 1) * p, j * m : (j + 1) * m] = C @ powers[k - 1 - j] @ B
        return Phi, Gam

    def reset(self) -> None:
        """Forget the previous plan (the fallback of a failed step)."""
        self._plan = None
        self.last_solution = None
        self.last_step_status = ""

    def estimate_state(self, u_ini, y_ini) -> np.ndarray:
        """The least-squares state at the current step from the past window.

        Parameters
        ----------
        u_ini : array_like (T_ini, m)
            The last inputs.
        y_ini : array_like (T_ini, p)
            The last measured outputs.

        Returns
        -------
        ndarray (nx,)
            ``x_t`` propagated from the estimate of ``x_{t-T_ini}`` (minimum norm where the
            window does not observe the state).
        """
        u = np.asarray(u_ini, float).reshape(-1)
        y = np.asarray(y_ini, float).reshape(-1)
        x_past = self._O_pinv @ (y - self._G @ u)
        return self._AT @ x_past + self._AB @ u

    def make_step(self, u_ini, y_ini, y_ref, u_ref=None, lambda_g=None, lambda_y=None):
        """The first planned input at this step (the DeePC ``make_step`` signature).

        Parameters
        ----------
        u_ini, y_ini : array_like
            The last ``T_ini`` inputs and outputs.
        y_ref : array_like (horizon, p)
            Output reference over the horizon.
        u_ref : array_like (horizon, m), optional
            Input reference (default 0).
        lambda_g, lambda_y : float, optional
            Ignored (no regularizer): accepted so that ``simulate`` can pass them.

        Returns
        -------
        ndarray (m,)
            ``u_t``; after a step whose answer failed the check, the previous plan shifted
            by one step (0 without one), clipped to the input bounds.
        """
        t0 = time.perf_counter()
        N, m = self.horizon, self.m
        x = self.estimate_state(u_ini, y_ini)
        r = np.asarray(y_ref, float).reshape(-1)
        ur = np.zeros(N * m) if u_ref is None else np.asarray(u_ref, float).reshape(-1)
        free = self._Phi @ x
        q = self._Gam.T @ self._Qb @ (free - r) - self._Rb @ ur
        U, status, info = self._solve(q, free)
        if U is None:
            prev = self._plan
            U = np.zeros(N * m) if prev is None else np.concatenate([prev[m:], prev[-m:]])
            U = np.clip(U, self._lb, self._ub)
            status_step = f"{status} -> fallback"
        else:
            status_step = "solved"
        self._plan = U
        plan_u = U.reshape(N, m)
        plan_y = (free + self._Gam @ U).reshape(N, self.p)
        info["x_hat"] = x
        self.last_solution = MPCStep(
            plan_u, plan_y, "solved" if status == "solved" else status, 0.0, info
        )
        self.last_solution.solve_time = time.perf_counter() - t0
        self.last_step_status = status_step
        return plan_u[0].copy()

    def _solve(self, q: np.ndarray, free: np.ndarray):
        H = self._H
        rows = np.isfinite(self._ylo) | np.isfinite(self._yhi)
        boxed = np.isfinite(self._lb).any() or np.isfinite(self._ub).any()
        scale = max(1.0, float(np.abs(H).max()), float(np.abs(q).max()))
        if not rows.any() and not boxed:
            U = np.linalg.solve(H, -q)
            res = float(np.abs(H @ U + q).max())
            if res <= self.tol * scale:
                return U, "solved", {"dual_residual": res}
            return None, f"mpc: linear solve residual {res:.2g}", {}
        import qpsolvers

        G, h = [], []
        hi, lo = np.isfinite(self._yhi), np.isfinite(self._ylo)
        if hi.any():
            G.append(self._Gam[hi])
            h.append(self._yhi[hi] - free[hi])
        if lo.any():
            G.append(-self._Gam[lo])
            h.append(free[lo] - self._ylo[lo])
        prob = qpsolvers.Problem(
            H,
            q,
            np.vstack(G) if G else None,
            np.concatenate(h) if h else None,
            lb=np.where(np.isfinite(self._lb), self._lb, -1e20) if boxed else None,
            ub=np.where(np.isfinite(self._ub), self._ub, 1e20) if boxed else None,
        )
        try:
            sol = qpsolvers.solve_problem(prob, solver=self.solver)
        except Exception as exc:  # a solver error is a failed step, as for DeePC
            return None, f"mpc: {self.solver} raised {type(exc).__name__}", {}
        if not sol.found or sol.x is None:
            return None, f"mpc: {self.solver} found no solution", {}
        figures = {
            "primal_residual": float(sol.primal_residual()),
            "dual_residual": float(sol.dual_residual()),
            "gap": float(abs(sol.duality_gap())),
        }
        if max(figures.values()) > self.tol * scale * 10:
            return None, "mpc: answer not certified (residuals or gap)", figures
        return np.asarray(sol.x, float), "solved", figures


def evaluate_reference(task) -> dict:
    """One closed loop of the model-based MPC on a task's scenario and seed.

    Parameters
    ----------
    task : RunTask
        Its scenario, seed, data seed and solver (the DeePC controller built from them
        gives the horizon, weights and bounds); its ``spec`` is not used.

    Returns
    -------
    dict
        As :func:`~deepc_casadi.experiments.tasks.evaluate` (λ_g is NaN throughout).
    """
    import warnings

    from .. import simulate
    from .tasks import controller_for

    sc = task.scenario
    ctrl = controller_for(sc, task.data_seed, task.solver)
    plant = sc.make_plant()
    mpc = ModelMPC(plant.matrices, ctrl.spec)
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(
            plant,
            mpc,
            steps=sc.steps,
            reference=sc.reference,
            noise=sc.make_noise(),
            x0=sc.initial_state(),
            seed=task.seed,
            control_start=sc.control_start,
        )
    return dict(
        tuner=task.tuner,
        seed=task.seed,
        data_seed=task.data_seed,
        y=res.y,
        y_true=res.y_true,
        u=res.u,
        r=res.r,
        lambda_g=res.lambda_g,
        status=list(res.status),
        outcome=list(res.outcome),
        solve_time=res.solve_time,
        control_start=res.control_start,
        wall_time=time.perf_counter() - t0,
        cpu_time=time.process_time() - c0,
    )
