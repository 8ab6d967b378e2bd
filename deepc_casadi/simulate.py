"""Closed-loop simulation of a plant (a CasADi Function) under a DeePC controller.

Timeline of step ``t``: the controller sees ``u_{t-T_ini..t-1}`` and the measured
``y_{t-T_ini..t-1}``, the tuner proposes λ_g (and, through its optional ``lambda_y``
attribute, λ_y), the plan's first input ``u_t`` is applied, clipped to the plant's actuator
limits (:func:`actuator_limits`), the plant moves ``x_t -> x_{t+1}`` and
``y_t = h(x_t, u_t)`` is measured with noise. Before ``control_start`` (and while fewer than
``T_ini`` samples exist) the input is 0 (clipped to the controller's input bounds when these
exclude 0, then to the actuator limits).

Each controlled step calls :meth:`DeePC.make_step`, which applies the controller's documented
fallback when a step is not solved (the previous plan shifted, clipped to the input bounds;
with no plan left, 0 clipped to the bounds); the status records it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import validation
from .checks import outcome_of
from .controller import DeePC
from .online import DataPolicyRun, OnlineData

__all__ = ["ClosedLoopHistory", "SimulationResult", "actuator_limits", "simulate"]


@dataclass
class ClosedLoopHistory:
    """Signals of a closed-loop run, filled step by step (what tuners see).

    Attributes
    ----------
    dt : float
        Sample time (s).
    y : ndarray (steps, p)
        Measured (noisy) outputs.
    u : ndarray (steps, m)
        Applied inputs.
    r : ndarray (steps, p)
        Output reference at each step.
    lambda_g : ndarray (steps,)
        λ_g used at each step (NaN before control starts).
    t : int
        Number of completed steps (``y[:t]`` is valid).
    Q, R : ndarray
        The controller's weights, for tuners that score the run.
    control_start : int
        First step at which the controller acts (``max(control_start, T_ini)``).
    status : list of str
        Status of each completed step (``"open-loop"``, ``"solved"`` or the reason plus
        ``" -> fallback"``), so a tuner can see failed or fallback steps.
    """

    dt: float
    y: np.ndarray
    u: np.ndarray
    r: np.ndarray
    lambda_g: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    t: int = 0
    control_start: int = 0
    status: list = field(default_factory=list)


@dataclass
class SimulationResult:
    """Outcome of :func:`simulate` (arrays over ``steps``).

    Attributes
    ----------
    time : ndarray (steps,)
        ``t·dt``.
    y, y_true : ndarray (steps, p)
        Measured and noise-free outputs.
    x : ndarray (steps + 1, nx)
        Plant states.
    u, r : ndarray
        Applied inputs and references.
    lambda_g : ndarray
        λ_g per step (NaN while not controlling).
    solve_time : ndarray
        Seconds per controller call (NaN while not controlling).
    status : list of str
        ``"open-loop"``, ``"solved"`` or the reason plus ``" -> fallback"``.
    stage_cost : ndarray
        ``(y - r)ᵀQ(y - r) + (u - u_ref)ᵀR(u - u_ref)`` per step with the controller's ``Q``,
        ``R``, the measured ``y``, the applied (saturated) ``u`` and the input reference of
        that step (0 without ``u_ref``).
    control_start : int
        The step at which the controller started.
    info : dict
        ``saturated_steps``: steps whose input the plant's own limits (``plant.u_min``,
        ``plant.u_max``) clipped.
    u_plan, y_plan : ndarray (steps, horizon, m) and (steps, horizon, p), or None
        With ``simulate(..., keep_plans=True)``: the planned inputs and predicted outputs
        of each step (``[t, k]`` is the plan for step ``t + k`` made at step ``t``); NaN
        for the steps that were not controlled or not solved. None otherwise.
    outcome : list
        Per step the controller's :class:`~deepc_casadi.checks.Outcome` (None while not
        controlling); a step whose outcome is not ``SOLVED`` applied the fallback input.
    data_updates : list of DataEvent
        With ``simulate(..., data=OnlineData(...))``: every update tried (step, excitation
        margin, updated or the refusal's reason); empty otherwise.
    """

    time: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    x: np.ndarray
    u: np.ndarray
    r: np.ndarray
    lambda_g: np.ndarray
    solve_time: np.ndarray
    status: list
    stage_cost: np.ndarray
    control_start: int = 0
    info: dict = field(default_factory=dict)
    u_plan: np.ndarray | None = None
    y_plan: np.ndarray | None = None
    outcome: list = field(default_factory=list)
    data_updates: list = field(default_factory=list)

    def __repr__(self) -> str:
        steps = len(self.status)
        controlled = int(np.count_nonzero(np.isfinite(self.solve_time)))
        dt = float(self.time[1] - self.time[0]) if steps > 1 else float("nan")
        med = float(np.nanmedian(self.solve_time)) * 1e3 if controlled else float("nan")
        return (
            f"SimulationResult(steps={steps}, dt={dt:g} s, control_start={self.control_start}, "
            f"not solved={self.n_failed} of {controlled} controlled steps, "
            f"median solve={med:.3g} ms, y: {self.y.shape}, u: {self.u.shape})"
        )

    @property
    def fallback(self) -> np.ndarray:
        """Boolean per step: the controller's answer was not used (a fallback input was)."""
        return np.array([o is not None and not o.ok for o in self._outcomes()], dtype=bool)

    @property
    def n_failed(self) -> int:
        """Number of controlled steps that were not solved."""
        return int(self.fallback.sum())

    def _outcomes(self) -> list:
        if len(self.outcome) == len(self.status):
            return self.outcome
        # a result built by hand, with statuses only
        return [None if s == "open-loop" else outcome_of(s.split(" -> ")[0]) for s in self.status]

    def plot(
        self,
        axes=None,
        *,
        lambda_g: bool | None = None,
        title: str | None = None,
        predictions: bool = False,
    ):
        """Outputs with their references, inputs and λ_g against time.

        Steps whose input came from the fallback (the answer was not solved) are shaded red
        on every panel; a dotted line marks the step at which the controller started.

        Parameters
        ----------
        axes : sequence of matplotlib Axes, optional
            Where to draw: outputs, inputs and (with the λ_g panel) λ_g. Default: a new
            figure from ``matplotlib.pyplot``.
        lambda_g : bool, optional
            Whether to draw the λ_g panel (log scale). Default: only when λ_g changed
            during the run (a tuner); a constant λ_g is given in the title.
        title : str, optional
            Figure title; default: the number of steps not solved (and λ_g when constant);
            ``""`` for none.
        predictions : bool, optional
            Also draw the plans over time: from up to 25 evenly spaced solved steps, the
            predicted outputs and planned inputs over the horizon, thin lines in each
            channel's colour starting at the step they were made (needs
            ``simulate(..., keep_plans=True)``).

        Returns
        -------
        matplotlib.figure.Figure
            The figure drawn into.

        Raises
        ------
        ValueError
            If ``axes`` does not hold one Axes per panel, or ``predictions=True`` for a
            run simulated without ``keep_plans=True``.

        Examples
        --------
        >>> import matplotlib
        >>> matplotlib.use("Agg")
        >>> from deepc_casadi import DeePC, simulate
        >>> from deepc_casadi.presets import RECOMMENDED_LTI
        >>> from plants import GaussianNoise, collect_data, paper_lti
        >>> plant = paper_lti()
        >>> u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
        >>> res = simulate(plant, DeePC(u, y, **RECOMMENDED_LTI), steps=50, x0=[0.05, 0.0])
        >>> fig = res.plot()
        >>> [ax.get_ylabel() for ax in fig.axes]
        ['output', 'input']

        ``fig.savefig("closed_loop.png")`` writes it to a file.
        """
        from .plotting import plot_result

        return plot_result(self, axes, lambda_g=lambda_g, title=title, predictions=predictions)


def _checked_weight(value, name: str, said: str, expected: str) -> float:
    """``value`` as a float (:func:`validation.check_positive`); anything else is refused
    with the ``ValueError`` "<said> = <value><where>; it must be <expected>"."""
    try:
        return validation.check_positive(value, name)
    except TypeError as err:
        shown, cause = repr(value), err
    except ValueError as err:
        shown, cause = repr(float(value)), err
    raise ValueError(f"{said.format(shown)}; it must be {expected}") from cause


def _proposal(value, t: int) -> float:
    """A tuner's λ_g as a float; anything else, also None, a string or a bool, is refused
    with a ``ValueError`` that names the step."""
    return _checked_weight(
        value, "lambda_g", f"tuner proposed lambda_g = {{}} at step {t}", "a finite number > 0"
    )


def _tuner_lambda_y(tuner, t: int) -> float | None:
    """The tuner's optional ``lambda_y`` attribute: None (absent or None: the controller's own
    λ_y) or a finite float > 0; anything else is refused with a ``ValueError`` naming the step."""
    value = getattr(tuner, "lambda_y", None)
    if value is None:
        return None
    return _checked_weight(
        value,
        "lambda_y",
        f"tuner.lambda_y = {{}} at step {t}",
        "None (the controller's own lambda_y) or a finite number > 0",
    )


def actuator_limits(plant, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The plant's own input limits ``(u_min, u_max)`` as ``(m,)`` arrays, ``∓inf`` where
    the plant has none: the saturation :func:`simulate` applies to every input.

    Parameters
    ----------
    plant : plants.Plant
        Any object; its optional ``u_min`` and ``u_max`` (scalars or ``(m,)``) are read.
    m : int
        Number of inputs.

    Returns
    -------
    u_min, u_max : ndarray (m,)
        The limits (``-inf`` / ``inf`` when the attribute is absent or None).

    Examples
    --------
    >>> from plants import paper_lti
    >>> actuator_limits(paper_lti(), 2)
    (array([-inf, -inf]), array([inf, inf]))
    """
    lo = getattr(plant, "u_min", None)
    hi = getattr(plant, "u_max", None)
    lo = np.full(m, -np.inf) if lo is None else np.asarray(lo, dtype=float)
    hi = np.full(m, np.inf) if hi is None else np.asarray(hi, dtype=float)
    return np.broadcast_to(lo, (m,)), np.broadcast_to(hi, (m,))


def _dense(step: ca.Function) -> ca.Function:
    """``step`` with dense inputs and outputs (itself when they already are)."""
    sp_in = [step.sparsity_in(i) for i in range(step.n_in())]
    sp_out = [step.sparsity_out(i) for i in range(step.n_out())]
    if all(s.is_dense() for s in sp_in + sp_out):
        return step
    args = [ca.MX.sym(f"i{i}", s.size1(), s.size2()) for i, s in enumerate(sp_in)]
    outs = step.call(args)
    return ca.Function(f"{step.name()}_dense", args, [ca.densify(o) for o in outs])


def _initial_state(plant, x0) -> np.ndarray:
    """The run's initial state: ``x0``, else ``plant.x0``, else zeros (checked length)."""
    if x0 is not None:
        return np.ravel(np.asarray(x0, dtype=float))
    if getattr(plant, "x0", None) is None:
        return np.zeros(plant.nx)
    try:
        xp = np.ravel(np.asarray(plant.x0, dtype=float))
    except (TypeError, ValueError) as exc:
        raise TypeError(f"plant.x0 must be a numeric vector of length nx = {plant.nx}") from exc
    if xp.size != plant.nx or not np.all(np.isfinite(xp)):
        raise ValueError(
            f"plant.x0 must be a finite vector of length nx = {plant.nx}, got {plant.x0!r}"
        )
    return xp


def _reference_array(
    reference, steps: int, horizon: int, p: int, dt: float, name: str = "reference"
) -> np.ndarray:
    """``reference`` (output or input) as ``(steps + horizon, p)`` rows, row ``t`` for step
    ``t``: a constant or vector is held, a short array has its last row held, a callable is
    evaluated at ``t·dt``."""
    total = steps + horizon
    expected = (
        f"{name} must be a scalar, a ({p},) vector, a (steps, {p}) array or a function of "
        f"time returning ({p},)"
    )
    if callable(reference):
        r = np.array([np.ravel(reference(k * dt)) for k in range(total)], dtype=float)
        if r.ndim != 2 or r.shape[1] != p:
            raise ValueError(f"{expected}, got a function returning shape {r.shape[1:]}")
    else:
        if reference is None or isinstance(reference, (str, bytes)):
            raise TypeError(f"{expected}, got {type(reference).__name__}")
        if np.iscomplexobj(reference):
            raise TypeError(f"{expected}, got complex values")
        try:
            r = np.asarray(reference, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{expected}, got {type(reference).__name__}") from exc
        if r.ndim == 0 or (r.ndim == 1 and r.size == p):
            r = np.broadcast_to(r.reshape(1, -1), (total, p)).copy()
        elif r.ndim != 2 or r.shape[1] != p or r.shape[0] == 0:
            raise ValueError(f"{expected}, got shape {r.shape}")
        elif r.shape[0] < total:
            # the last value is held for the remaining steps and the final horizon (documented)
            r = np.vstack([r, np.repeat(r[-1:], total - r.shape[0], axis=0)])
    if not np.all(np.isfinite(r[:total])):
        bad = int(np.argwhere(~np.isfinite(r[:total]))[0][0])
        raise ValueError(f"{name} contains NaN or inf (first at step {bad})")
    return r[:total]


def simulate(
    plant,
    controller: DeePC,
    tuner=None,
    *,
    steps: int,
    reference=0.0,
    noise=None,
    x0=None,
    seed: int | np.random.Generator | None = None,
    control_start: int = 0,
    u_ref=None,
    progress: bool = False,
    callback: Callable | None = None,
    keep_plans: bool = False,
    data: OnlineData | None = None,
) -> SimulationResult:
    """Run ``plant`` in closed loop with ``controller`` for ``steps`` samples.

    Parameters
    ----------
    plant : plants.Plant
        Anything with ``step`` (a ``casadi.Function`` ``(x, u) -> (x_next, y)``), ``nx``,
        ``nu``, ``ny``, ``dt`` and ``x0``.
    controller : DeePC
        Built on data of the same plant.
    tuner : Tuner, optional
        Chooses λ_g each step; ``None`` uses the controller's own ``lambda_g``. A tuner with
        a ``lambda_y`` attribute that is not None also sets λ_y: it is read at every step
        right after ``propose`` and passed to the solve (it must be finite and > 0); without
        the attribute, or when it is None, the controller's own ``lambda_y`` is used.
    steps : int
        Number of samples.
    reference : float, array_like or callable
        Output reference: a constant, a ``(p,)`` vector, a ``(K, p)`` array (row ``t`` for
        step ``t``; rows beyond ``steps`` are the last horizon's lookahead, and an array
        shorter than ``steps + horizon`` rows has its last row held), or ``f(time) -> (p,)``
        evaluated at ``t·dt``.
    noise : noise model, optional
        ``noise.sample(n, ny, dt, rng)`` gives the additive output noise.
    x0 : array_like, optional
        Initial state (default ``plant.x0``; zeros when that is None).
    seed : int or Generator, optional
        Seeds the noise.
    control_start : int
        First step at which the controller acts. It cannot act before ``T_ini`` samples
        exist: a smaller value is raised to ``T_ini`` (with a warning).
    u_ref : float, array_like or callable, optional
        Input reference, time-indexed like ``reference``: a constant, an ``(m,)`` vector, a
        ``(K, m)`` array (row ``t`` for step ``t``; each solve gets rows ``t .. t+horizon-1``,
        rows past the end hold the last one), or ``f(time) -> (m,)``. Default: 0. It enters
        the controller's cost as ``(u - u_ref)ᵀR(u - u_ref)`` and the result's
        ``stage_cost`` the same way.
    progress : bool
        Show a progress bar (tqdm).
    callback : callable, optional
        ``callback(t, solution)`` after each controller call.
    keep_plans : bool
        Record every solved step's plan (``u_plan``, ``y_plan`` of the result, for
        ``plot(predictions=True)``); off by default: ``steps × horizon × (m + p)`` floats.
    data : OnlineData, optional
        Replace the controller's data from the closed loop while it runs (every ``k`` steps,
        the last ``T`` samples, optionally with a probing signal;
        :class:`~deepc_casadi.online.OnlineData`). Each decision is recorded in the result's
        ``data_updates``. The controller keeps the last data after the run.

    Returns
    -------
    SimulationResult

    Raises
    ------
    TypeError, ValueError
        For a bad argument (the message names it, with what was received and expected), a
        tuner proposing a λ_g (or holding a ``lambda_y``) that is not finite and > 0, or noise
        samples of the wrong shape.
    FloatingPointError
        When the plant returns a non-finite state or output (a diverged model): the step is
        named; the run is not continued on NaN measurements.

    Examples
    --------
    Regulating ``paper_lti()`` from an offset with the settings of docs/closed_loop.md §2
    (open loop, this offset grows to 0.27 and still rings at 0.25 after 2 s):

    >>> from deepc_casadi.presets import RECOMMENDED_LTI
    >>> from plants import GaussianNoise, collect_data, paper_lti
    >>> plant = paper_lti()
    >>> u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    >>> ctrl = DeePC(u, y, **RECOMMENDED_LTI)
    >>> res = simulate(plant, ctrl, steps=100, x0=[0.05, 0.0], noise=GaussianNoise(1e-6), seed=1)
    >>> res.y.shape, res.u.shape, res.status[:3]
    ((100, 2), (100, 2), ['open-loop', 'open-loop', 'solved'])
    >>> res.n_failed, bool(abs(res.y[-10:]).max() < 0.01)
    (0, True)
    """
    validation.check_simulate_args(
        plant=plant,
        controller=controller,
        tuner=tuner,
        steps=steps,
        noise=noise,
        x0=x0,
        control_start=control_start,
        callback=callback,
        seed=seed,
    )
    r, ur, v = _signals(plant, controller, steps, reference, u_ref, noise, seed)
    loop = _Loop(plant, controller, steps, r, ur, v, _initial_state(plant, x0))
    if tuner is not None:
        tuner.reset()
    if not isinstance(keep_plans, bool):
        raise TypeError(f"keep_plans must be True or False, got {keep_plans!r}")
    loop.keep_plans(keep_plans)
    if data is not None and not isinstance(data, OnlineData):
        raise TypeError(f"data must be an OnlineData or None, got {data!r}")
    loop.policy = None if data is None else DataPolicyRun(data, controller)
    step = _PlantStep(plant, controller.m, controller.p)
    controller.reset()
    start = _start(control_start, controller.T_ini)
    loop.run(step, controller, tuner, start, callback, _steps(steps, progress))
    return loop.result(float(plant.dt), start, controller.spec)


def _signals(plant, controller: DeePC, steps: int, reference, u_ref, noise, seed):
    """The run's output reference ``r``, input reference ``ur`` (None: 0) and output noise
    ``v``, each checked."""
    m, p, N = controller.m, controller.p, controller.horizon
    if plant.nu != m or plant.ny != p:
        raise ValueError(
            f"plant has nu={plant.nu}, ny={plant.ny} but the controller was built for m={m}, p={p}"
        )
    dt = float(plant.dt)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    r = _reference_array(reference, steps, N, p, dt)
    # None keeps the controller's fast path (u_ref = 0 is written without reading an array)
    ur = None if u_ref is None else _reference_array(u_ref, steps, N, m, dt, "u_ref")
    v = np.zeros((steps, p)) if noise is None else np.asarray(noise.sample(steps, p, dt, rng))
    if v.shape != (steps, p) or not np.all(np.isfinite(v)):
        raise ValueError(
            f"noise.sample({steps}, {p}, dt, rng) must return finite values of shape "
            f"({steps}, {p}), got shape {v.shape}"
            + ("" if v.shape != (steps, p) else " with NaN or inf")
        )
    return r, ur, v


def _start(control_start: int, T_ini: int) -> int:
    """The first controlled step: ``control_start``, raised to ``T_ini`` (with a warning
    when it was positive but shorter)."""
    if 0 < control_start < T_ini:
        warnings.warn(
            f"control_start={control_start} is shorter than T_ini={T_ini}: the controller "
            f"needs T_ini past samples and starts at step {T_ini}",
            stacklevel=3,
        )
    return max(int(control_start), T_ini)


def _steps(steps: int, progress: bool):
    """The step indices, through a progress bar (tqdm) when asked."""
    if not progress:
        return range(steps)
    from tqdm.auto import tqdm

    return tqdm(range(steps), desc="closed loop", unit="step")


class _PlantStep:
    """The plant's step ``(x, u) -> (x_next, y)`` through a buffer: no DM conversion per
    step (a buffer holds nonzeros only, so a step with structurally sparse inputs or
    outputs is first made dense)."""

    def __init__(self, plant, m: int, p: int) -> None:
        buf, self._trig = _dense(plant.step).buffer()
        self.x, self.u = np.zeros(plant.nx), np.zeros(m)
        self.x_next, self.y = np.zeros(plant.nx), np.zeros(p)
        for i, a in enumerate((self.x, self.u)):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate((self.x_next, self.y)):
            buf.set_res(i, memoryview(a))
        self._buf = buf  # the buffer must outlive its trigger

    def __call__(self, t: int, x: np.ndarray, u: np.ndarray) -> None:
        """Move from ``x`` under ``u`` into ``x_next``, ``y``; a non-finite result raises."""
        self.x[:] = x
        self.u[:] = u
        self._trig()
        if not (np.all(np.isfinite(self.x_next)) and np.all(np.isfinite(self.y))):
            # a diverged or broken plant model: the controller would be fed NaN next step
            raise FloatingPointError(
                f"the plant returned a non-finite state or output at step {t} (input "
                f"{u.tolist()}, state {x.tolist()}): the plant model diverged"
            )


class _Loop:
    """The signals of one closed-loop run, filled step by step by :meth:`run`.

    Parameters
    ----------
    plant : plants.Plant
        The plant (its state size and sample time).
    controller : DeePC
        The controller (sizes, weights, input bounds).
    steps : int
        Number of samples.
    r, ur, v : ndarray
        Output reference, input reference (None: 0) and output noise (:func:`_signals`).
    x0 : ndarray
        Initial state.
    """

    def __init__(self, plant, controller: DeePC, steps: int, r, ur, v, x0) -> None:
        m, p, N = controller.m, controller.p, controller.horizon
        self.steps, self.N, self.r, self.ur, self.v = steps, N, r, ur, v
        self.x = np.zeros((steps + 1, plant.nx))
        self.x[0] = x0
        self.y, self.y_true = np.zeros((steps, p)), np.zeros((steps, p))
        self.u = np.zeros((steps, m))
        self.lam = np.full(steps, np.nan)
        self.times = np.full(steps, np.nan)
        self.status: list[str] = []
        self.outcome: list = []
        spec = controller.spec
        self.hist = ClosedLoopHistory(
            float(plant.dt), self.y, self.u, r[:steps], self.lam, spec.Q, spec.R, 0, 0, self.status
        )
        self.u_plan: np.ndarray | None = None
        self.y_plan: np.ndarray | None = None
        self.saturated = 0
        self._plant = plant
        self.policy: DataPolicyRun | None = None

    def keep_plans(self, keep: bool) -> None:
        """Record each solved step's plan (``u_plan``, ``y_plan``; NaN elsewhere)."""
        if keep:
            steps, N = self.steps, self.N
            self.u_plan = np.full((steps, N, self.u.shape[1]), np.nan)
            self.y_plan = np.full((steps, N, self.y.shape[1]), np.nan)

    def run(self, step: _PlantStep, controller: DeePC, tuner, start: int, callback, it) -> None:
        """Every step ``t`` of ``it``: the input (open loop before ``start``), the plant's
        move, the measurement, and the tuner's observation."""
        hist = self.hist
        m = self.u.shape[1]
        ulo, uhi = controller.spec.u_min, controller.spec.u_max
        # the plant's actuators saturate whatever the controller asks (counted in the result)
        p_lo, p_hi = actuator_limits(self._plant, m)
        hist.control_start = start
        for t in it:
            hist.t = t
            if t < start:
                u_t = np.clip(np.zeros(m), ulo, uhi)
                self.status.append("open-loop")
                self.outcome.append(None)
            else:
                u_t = self._control(t, controller, tuner, callback)
                if self.policy is not None:
                    u_t = self.policy.probe(u_t)
            if np.any(u_t < p_lo) or np.any(u_t > p_hi):
                self.saturated += 1
                u_t = np.clip(u_t, p_lo, p_hi)
            step(t, self.x[t], u_t)
            self.x[t + 1] = step.x_next
            self.y_true[t] = step.y
            self.y[t] = step.y + self.v[t]
            self.u[t] = u_t
            hist.t = t + 1
            if tuner is not None and t >= start:
                tuner.observe(t, hist)
            if self.policy is not None and t >= start:
                self.policy.after(t, self.u, self.y, controller)

    def _control(self, t: int, controller: DeePC, tuner, callback) -> np.ndarray:
        """The controller's input at step ``t`` (λ_g, λ_y from the tuner when there is one)."""
        if tuner is None:
            lam_t, lam_y_t = controller.lambda_g, None
        else:
            lam_t = _proposal(tuner.propose(t, self.hist), t)
            # read after propose, which may set it (None: the controller's own λ_y)
            lam_y_t = _tuner_lambda_y(tuner, t)
        self.lam[t] = lam_t
        Ti, N, ur = controller.T_ini, self.N, self.ur
        u_t = controller.make_step(
            self.u[t - Ti : t],
            self.y[t - Ti : t],
            self.r[t : t + N],
            u_ref=None if ur is None else ur[t : t + N],
            lambda_g=lam_t,
            lambda_y=lam_y_t,
        )
        sol = controller.last_solution
        self.times[t] = sol.solve_time
        if self.u_plan is not None and sol.status == "solved":
            self.u_plan[t], self.y_plan[t] = sol.u, sol.y
        if callback is not None:
            callback(t, sol)
        self.status.append(controller.last_step_status)
        self.outcome.append(getattr(sol, "outcome", None) or outcome_of(sol.status))
        return u_t

    def result(self, dt: float, start: int, spec) -> SimulationResult:
        """The :class:`SimulationResult` of the finished run."""
        steps, r, ur = self.steps, self.r, self.ur
        e = self.y - r[:steps]
        eu = self.u if ur is None else self.u - ur[:steps]
        stage = np.einsum("ti,ij,tj->t", e, spec.Q, e) + np.einsum("ti,ij,tj->t", eu, spec.R, eu)
        return SimulationResult(
            time=np.arange(steps) * dt,
            y=self.y,
            y_true=self.y_true,
            x=self.x,
            u=self.u,
            r=r[:steps],
            lambda_g=self.lam,
            solve_time=self.times,
            status=self.status,
            stage_cost=stage,
            control_start=start,
            info={"saturated_steps": self.saturated},
            u_plan=self.u_plan,
            y_plan=self.y_plan,
            outcome=self.outcome,
            data_updates=[] if self.policy is None else self.policy.events,
        )
