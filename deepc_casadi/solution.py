"""What one step returns (:class:`DeePCSolution`) and the step's internal records."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .backends import BackendResult
from .checks import Outcome, Verdict, outcome_of

_SOLVED = Outcome.SOLVED

__all__ = ["DeePCSolution", "Certified", "Attempt"]


@dataclass(frozen=True)
class Certified:
    """The last certified step's QP answer and data, for :meth:`DeePC.sensitivity`.

    Attributes
    ----------
    x, w : ndarray
        Primal point and row multipliers.
    q, b, lo, hi : ndarray
        The step's QP vectors.
    params : ndarray
        The parameter vector.
    polished : bool
        Whether the answer came from a verified active-set solve.
    solver : str
        Who answered.
    """

    x: np.ndarray
    w: np.ndarray
    q: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    params: np.ndarray
    polished: bool
    solver: str


@dataclass(slots=True)
class Attempt:
    """One solver's answer to a step, recovered and checked.

    Attributes
    ----------
    res : BackendResult
        The QP answer.
    Mg, g, sigma : ndarray
        ``[Up; Yp; Uf; Yf] g``, ``g`` and the past-output slack.
    cost : float
        ``J(g, σ)``.
    verdict : Verdict
        The checks' decision.
    stopped_late : bool
        The step's time budget was spent when this answer was judged.
    """

    res: BackendResult
    Mg: np.ndarray
    g: np.ndarray
    sigma: np.ndarray
    cost: float
    verdict: Verdict
    stopped_late: bool = False


@dataclass
class DeePCSolution:
    """Result of one :meth:`DeePC.solve`.

    Attributes
    ----------
    u : ndarray (horizon, m)
        Planned inputs ``u_t .. u_{t+N-1}`` (``Uf g``, clipped onto the input bounds, which the
        checks let it exceed by at most ``check_tol`` times the larger of the channel's
        ``max|data|`` and the bound).
    y : ndarray (horizon, p)
        Predicted outputs ``y_t .. y_{t+N-1}``.
    g : ndarray (Nc,)
        Hankel combination.
    sigma_y : ndarray (T_ini, p)
        Slack on the past outputs.
    cost : float
        ``J(g, σ_y)`` of the DeePC problem at the solution (constants included, no ½).
    status : str
        ``"solved"`` only when the answer passed every check; otherwise the reason.
    solve_time : float
        Seconds spent in the step (data evaluation + solver + recovery + checks).
    lambda_g, lambda_y : float
        Weights used (``lambda_y`` None with a hard past window).
    iterations : int
        Solver iterations.
    info : dict
        Check figures: ``eq_residual``, ``bound_violation``, ``gap`` (certified optimality gap,
        relative), ``solver_status``; ``solver`` (``"reused active set"`` when the previous
        step's active set gave a verified answer without a solver call), ``solver_time`` and
        ``times`` (seconds per phase: ``data``, ``kkt_reuse``, ``solver``, ``polish``,
        ``checks``).
    outcome : Outcome
        The kind of result (:class:`~deepc_casadi.checks.Outcome`), read from ``status``.
    """

    u: np.ndarray
    y: np.ndarray
    g: np.ndarray
    sigma_y: np.ndarray
    cost: float
    status: str
    solve_time: float
    lambda_g: float
    lambda_y: float | None
    iterations: int = 0
    info: dict = field(default_factory=dict)
    outcome: Outcome = field(init=False)

    def __post_init__(self) -> None:
        # read from the status text, so the two always agree (also after dataclasses.replace)
        self.outcome = outcome_of(self.status)

    @property
    def solved(self) -> bool:
        """True when ``status == "solved"``."""
        return self.status == "solved"

    @property
    def ok(self) -> bool:
        """True when the answer is certified (``outcome is Outcome.SOLVED``)."""
        return self.outcome is _SOLVED

    def __repr__(self) -> str:
        # the arrays are in the attributes; a printed solution says what happened
        solver = self.info.get("solver")
        return (
            f"DeePCSolution(status={self.status!r}, cost={self.cost:.6g}, "
            f"u: {self.u.shape}, y: {self.y.shape}, lambda_g={self.lambda_g:.3g}, "
            f"solve_time={self.solve_time * 1e3:.3g} ms"
            + (f", solver={solver!r}" if solver else "")
            + ")"
        )
