"""Plants whose parameters step or drift during a run (the "varying system parameters" case).

A :class:`~plants.Plant` is a map ``(x_t, u_t) -> (x_{t+1}, y_t)`` without a time input, so a
time-varying LTI plant carries its own clock: the state is ``[x; k]`` with ``k_{t+1} = k_t + 1``
and ``k_0 = 0`` (append a 0 to an initial state: :meth:`ChangingPlant.state`). Its matrices are

    ``A(k) = (1 − w(k)) A₀ + w(k) A₁``,  ``B(k) = (1 − w(k)) B₀ + w(k) B₁``,

with ``w(k) = 0`` before ``change_step`` and, from there, ``w = 1`` (a step, ``ramp_steps = 0``)
or ``w(k) = min((k − change_step) / ramp_steps, 1)`` (a linear drift). ``C`` and ``D`` do not
change, so ``y`` keeps its meaning. Data for a DeePC controller are collected on
:attr:`ChangingPlant.nominal`, the plant before the change.

* :func:`changing_lti` — any LTI plant with new ``A`` and/or ``B`` from ``change_step`` on;
* :func:`paper_lti_change` — the S-DeePC paper's 2x2 plant with ``A`` replaced or ``B`` scaled;
* :func:`triple_mass_spring_change` — the triple-mass-spring with scaled springs or inertias.

Examples
--------
>>> import numpy as np
>>> p = paper_lti_change(B_gain=0.5, change_step=2)
>>> p.nx, p.nominal.nx
(3, 2)
>>> x, y = p.simulate_open_loop(np.ones((4, 2)), x0=p.state([0.0, 0.0]))
>>> np.round(x[:, 0], 4).tolist()  # the input's effect halves from step 2 on
[0.0, 0.01, 0.0549, 0.1293, 0.2199]
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .plant import Plant, _as_vector
from .systems import _INERTIA, _SPRING_C, _triple_mass_spring_ct, _zoh, paper_lti
from .systems import triple_mass_spring as _triple_mass_spring

__all__ = ["ChangingPlant", "changing_lti", "paper_lti_change", "triple_mass_spring_change"]


@dataclass(eq=False)
class ChangingPlant(Plant):
    """A :class:`~plants.Plant` whose ``(A, B)`` change at ``change_step`` (see the module).

    The state is ``[x; k]`` (``nx = nominal.nx + 1``), the last entry the step counter.
    ``matrices`` is ``None``: the plant is not LTI over the run.

    Parameters
    ----------
    step, nx, nu, ny, dt, x0, name, u_min, u_max, matrices
        As :class:`~plants.Plant` (built by :func:`changing_lti`, which fills them).

    Attributes
    ----------
    nominal : Plant
        The plant before the change (collect DeePC's data on it).
    after : tuple of ndarray
        ``(A₁, B₁, C, D)`` once the change is complete.
    change_step : int
        First step whose matrices differ from ``nominal``'s (for a step change).
    ramp_steps : int
        0 for a step; else the steps of the linear drift from ``A₀, B₀`` to ``A₁, B₁``.
    """

    nominal: Plant | None = None
    after: tuple | None = dataclasses.field(default=None, repr=False)
    change_step: int = 0
    ramp_steps: int = 0

    def weight(self, k: int) -> float:
        """The blend ``w(k)`` of the after-change matrices at step ``k``.

        Parameters
        ----------
        k : int
            Step index (the clock state).

        Returns
        -------
        float
            0 before ``change_step``, 1 once the change is complete.
        """
        if self.ramp_steps == 0:
            return 1.0 if k >= self.change_step else 0.0
        return float(np.clip((k - self.change_step) / self.ramp_steps, 0.0, 1.0))

    def matrices_at(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A(k), B(k), C, D)``: the model that advances the state at step ``k``.

        Parameters
        ----------
        k : int
            Step index.

        Returns
        -------
        tuple of ndarray
            The four matrices of step ``k``.
        """
        A0, B0, C, D = self.nominal.matrices
        A1, B1 = self.after[0], self.after[1]
        w = self.weight(k)
        return (1 - w) * A0 + w * A1, (1 - w) * B0 + w * B1, C, D

    def state(self, x0: ArrayLike | None = None, k0: int = 0) -> np.ndarray:
        """The full initial state ``[x0; k0]`` of a run.

        Parameters
        ----------
        x0 : array_like, shape (nominal.nx,), optional
            Physical initial state (default: the nominal plant's ``x0``).
        k0 : int, optional
            Initial clock (default 0: the run starts at step 0).

        Returns
        -------
        ndarray, shape (nx,)
            ``x0`` with the clock appended.
        """
        n = self.nominal.nx
        x = self.nominal.x0 if x0 is None else _as_vector(x0, n, "x0")
        return np.append(x, float(k0))


def _check_step_count(value: object, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer number of steps, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def changing_lti(
    nominal: Plant,
    *,
    A: ArrayLike | None = None,
    B: ArrayLike | None = None,
    change_step: int,
    ramp_steps: int = 0,
    name: str | None = None,
) -> ChangingPlant:
    """An LTI plant whose ``A`` and/or ``B`` step (or drift) to new values at ``change_step``.

    Parameters
    ----------
    nominal : Plant
        The plant before the change; it must be LTI (``nominal.matrices`` set).
    A : array_like, shape (nx, nx), optional
        ``A`` after the change (default: unchanged).
    B : array_like, shape (nx, nu), optional
        ``B`` after the change (default: unchanged).
    change_step : int
        First step with changed matrices (``>= 0``); for the paper's 100 samples/s, 6 s is
        step 600.
    ramp_steps : int, optional
        0 (default): a step change. ``N > 0``: a linear drift reaching the new matrices at
        ``change_step + N``.
    name : str, optional
        Name of the plant (default ``nominal.name + "_change"``).

    Returns
    -------
    ChangingPlant
        State ``[x; k]``, ``x0 = [nominal.x0; 0]``, the nominal plant's ``dt`` and limits.

    Raises
    ------
    TypeError
        If ``nominal`` is not a Plant or a step count is not an integer.
    ValueError
        If ``nominal`` is not LTI, neither ``A`` nor ``B`` is given, a shape is wrong or an
        entry is not finite, or a step count is negative.
    """
    if not isinstance(nominal, Plant):
        raise TypeError(f"nominal must be a plants.Plant, got {type(nominal).__name__}")
    if nominal.matrices is None:
        raise ValueError("nominal must be an LTI plant (nominal.matrices is None)")
    if A is None and B is None:
        raise ValueError("give A and/or B: the matrices after the change")
    change_step = _check_step_count(change_step, "change_step", 0)
    ramp_steps = _check_step_count(ramp_steps, "ramp_steps", 0)
    A0, B0, C, D = nominal.matrices
    A1 = A0 if A is None else np.asarray(A, dtype=float)
    B1 = B0 if B is None else np.asarray(B, dtype=float)
    for label, got, want in (("A", A1, A0), ("B", B1, B0)):
        if got.shape != want.shape:
            raise ValueError(f"{label} must have shape {want.shape}, got {got.shape}")
        if not np.all(np.isfinite(got)):
            raise ValueError(f"{label} must be finite")

    n, m = nominal.nx, nominal.nu
    z = ca.SX.sym("x", n + 1)
    u = ca.SX.sym("u", m)
    x, k = z[:n], z[n]
    if ramp_steps == 0:
        # the clock holds integers: the half step keeps the comparison exact
        w = ca.if_else(k >= change_step - 0.5, 1.0, 0.0)
    else:
        w = ca.fmin(ca.fmax((k - change_step) / ramp_steps, 0.0), 1.0)
    Ak = (1 - w) * ca.DM(A0) + w * ca.DM(A1)
    Bk = (1 - w) * ca.DM(B0) + w * ca.DM(B1)
    x_next = ca.vertcat(ca.mtimes(Ak, x) + ca.mtimes(Bk, u), k + 1)
    y = ca.mtimes(ca.DM(C), x) + ca.mtimes(ca.DM(D), u)
    label = name if name is not None else f"{nominal.name}_change"
    fname = "".join(c if c.isalnum() else "_" for c in label)
    if not fname[:1].isalpha():
        fname = "p_" + fname
    step = ca.Function(fname, [z, u], [x_next, y], ["x", "u"], ["x_next", "y"])
    return ChangingPlant(
        step=step,
        nx=n + 1,
        nu=m,
        ny=nominal.ny,
        dt=nominal.dt,
        x0=np.append(nominal.x0, 0.0),
        name=label,
        u_min=nominal.u_min,
        u_max=nominal.u_max,
        matrices=None,
        nominal=nominal,
        after=(A1.copy(), B1.copy(), C, D),
        change_step=change_step,
        ramp_steps=ramp_steps,
    )


def paper_lti_change(
    *,
    A: ArrayLike | None = None,
    B_gain: float = 1.0,
    change_step: int = 600,
    ramp_steps: int = 0,
    x0: ArrayLike | None = None,
) -> ChangingPlant:
    """The S-DeePC paper's 2x2 plant (:func:`plants.paper_lti`) with ``A`` or ``B`` changed.

    Default change time: step 600 (6 s at the paper's 100 samples/s, where its noise doubles).
    For example ``B_gain=0.5`` halves the actuators' effect, and
    ``A=[[0.49, 4], [-0.066, 1.51]]`` moves ``|eig(A)|`` from 0.9995 to 1.0019 (unstable open
    loop).

    Parameters
    ----------
    A : array_like, shape (2, 2), optional
        ``A`` after the change (default unchanged).
    B_gain : float, optional
        ``B`` after the change is ``B_gain · 0.01 I`` (default 1: unchanged).
    change_step : int, optional
        First changed step (default 600).
    ramp_steps : int, optional
        0 (default): a step; ``N > 0``: a linear drift over ``N`` steps.
    x0 : array_like, shape (2,), optional
        Physical initial state (default zeros).

    Returns
    -------
    ChangingPlant
        ``nx = 3`` (the clock last), ``nu = ny = 2``.

    Raises
    ------
    ValueError
        If nothing changes (no ``A`` and ``B_gain == 1``), ``B_gain`` is not finite, or as
        :func:`changing_lti`.
    """
    nominal = paper_lti(x0=x0)
    g = float(B_gain)
    if not np.isfinite(g):
        raise ValueError(f"B_gain must be finite, got {B_gain!r}")
    B = None if g == 1.0 else g * nominal.matrices[1]
    return changing_lti(
        nominal, A=A, B=B, change_step=change_step, ramp_steps=ramp_steps, name="paper_lti_change"
    )


def triple_mass_spring_change(
    *,
    spring_scale: ArrayLike = (1.0, 1.0, 1.0, 1.0),
    inertia_scale: ArrayLike = (1.0, 1.0, 1.0),
    change_step: int = 300,
    ramp_steps: int = 0,
    dt: float = 0.1,
    tau: float = 0.01,
    x0: ArrayLike | None = None,
) -> ChangingPlant:
    """The triple-mass-spring (:func:`plants.triple_mass_spring`) with springs or masses changed.

    The after-change model is the exact zero-order-hold discretisation of the continuous model
    with spring constants ``c_i · spring_scale[i]`` and inertias ``Θ_i · inertia_scale[i]``
    (the damping constants stay). Default change time: step 300 (30 s at ``dt = 0.1``).

    Parameters
    ----------
    spring_scale : array_like, shape (4,), optional
        Factors of the four spring constants ``c1 .. c4`` (default unchanged).
    inertia_scale : array_like, shape (3,), optional
        Factors of the three disc inertias (default unchanged).
    change_step : int, optional
        First changed step (default 300).
    ramp_steps : int, optional
        0 (default): a step; ``N > 0``: a linear drift of the discrete matrices over ``N``
        steps.
    dt, tau : float, optional
        As :func:`plants.triple_mass_spring`.
    x0 : array_like, shape (8,), optional
        Physical initial state (default: the discs at 10 rad, as the nominal plant).

    Returns
    -------
    ChangingPlant
        ``nx = 9`` (the clock last), ``nu = 2``, ``ny = 3``, limits ``[-0.7, 0.7]``.

    Raises
    ------
    ValueError
        If a scale has the wrong length, is not finite and > 0, every scale is 1, or as
        :func:`changing_lti`.
    """
    nominal = _triple_mass_spring(dt=dt, tau=tau, x0=x0)
    cs = _as_vector(spring_scale, 4, "spring_scale")
    ts = _as_vector(inertia_scale, 3, "inertia_scale")
    if np.any(cs <= 0) or np.any(ts <= 0):
        raise ValueError("spring_scale and inertia_scale must be > 0")
    if np.all(cs == 1.0) and np.all(ts == 1.0):
        raise ValueError("every scale is 1: nothing changes")
    Ac, Bc, _ = _triple_mass_spring_ct(float(tau), _SPRING_C * cs, _INERTIA * ts)
    Ad, Bd = _zoh(Ac, Bc, float(dt))
    return changing_lti(
        nominal,
        A=Ad,
        B=Bd,
        change_step=change_step,
        ramp_steps=ramp_steps,
        name="triple_mass_spring_change",
    )
