"""The benchmark plants: the S-DeePC paper's 2x2 LTI system and the triple-mass-spring."""

import dataclasses

import numpy as np
from numpy.typing import ArrayLike

from .constructors import from_matrices, from_ode
from .plant import Plant

__all__ = ["paper_lti", "triple_mass_spring"]

# Rotating oscillating masses (do-mpc example; Fiedler & Lucia, ECC 2021).
_SPRING_C = np.array([2.697, 2.66, 3.05, 2.86]) * 1e-3
_SPRING_D = np.array([6.78, 8.01, 8.82]) * 1e-5
_INERTIA = np.array([2.25e-4, 2.25e-4, 2.25e-4])
_MOTOR_LIMIT = 0.7


def paper_lti(x0: ArrayLike | None = None) -> Plant:
    """The S-DeePC paper's 2x2 LTI plant.

    ``A = [[0.49, 4], [-0.066, 1.5]]``, ``B = 0.01 I``, ``C = I``, ``D = 0`` with
    ``dt = 0.01`` s (the paper's seconds read at 100 samples/s: its 2200-step runs last 22 s).
    ``|eig(A)| = sqrt(det A) = sqrt(0.999) = 0.9995``: a lightly damped complex pair. The
    paper states no actuator limits, so ``u_min = u_max = None``.

    Parameters
    ----------
    x0 : array_like, shape (2,), optional
        Default initial state; zeros when omitted.

    Returns
    -------
    Plant
        ``nx = nu = ny = 2``, with ``matrices = (A, B, C, D)``.

    Examples
    --------
    >>> p = paper_lti()
    >>> p.nx, p.nu, p.ny, p.dt
    (2, 2, 2, 0.01)
    >>> np.round(np.abs(np.linalg.eigvals(p.matrices[0])), 4).tolist()
    [0.9995, 0.9995]
    """
    A = np.array([[0.49, 4.0], [-0.066, 1.5]])
    B = 0.01 * np.eye(2)
    C = np.eye(2)
    D = np.zeros((2, 2))
    return from_matrices(A, B, C, D, dt=0.01, x0=x0, name="paper_lti")


def _triple_mass_spring_ct(
    tau: float, springs: np.ndarray = _SPRING_C, inertia: np.ndarray = _INERTIA
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time (A, B, C) of the triple-mass-spring; state
    ``[phi1, phi2, phi3, dphi1, dphi2, dphi3, phim1, phim2]`` (``springs``/``inertia``: the
    four spring constants and three inertias, changed by :mod:`plants.changes`)."""
    c1, c2, c3, c4 = springs
    th1, th2, th3 = inertia
    A = np.zeros((8, 8))
    A[0:3, 3:6] = np.eye(3)
    # Theta_i * phi_i'' = spring torques from both neighbours - viscous damping.
    A[3, [0, 1, 6]] = [-(c1 + c2) / th1, c2 / th1, c1 / th1]
    A[4, [0, 1, 2]] = [c2 / th2, -(c2 + c3) / th2, c3 / th2]
    A[5, [1, 2, 7]] = [c3 / th3, -(c3 + c4) / th3, c4 / th3]
    A[3:6, 3:6] = -np.diag(_SPRING_D / np.asarray(inertia))
    # The stepper motors follow their set-points with a first-order lag tau.
    A[6:8, 6:8] = -np.eye(2) / tau
    B = np.zeros((8, 2))
    B[6:8, :] = np.eye(2) / tau
    C = np.zeros((3, 8))
    C[:, 0:3] = np.eye(3)
    return A, B, C


def _zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    # exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]: exact for inputs held over the interval.
    nx, nu = B.shape
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx] = A
    M[:nx, nx:] = B
    import scipy.linalg  # here: keeps `import plants` light

    E = scipy.linalg.expm(M * dt)
    return E[:nx, :nx], E[:nx, nx:]


def triple_mass_spring(
    dt: float = 0.1,
    tau: float = 0.01,
    discrete: bool = True,
    x0: ArrayLike | None = None,
) -> Plant:
    """Triple-mass-spring ("rotating oscillating masses", do-mpc; Fiedler & Lucia, ECC 2021).

    Three discs on a torsional shaft, driven at both ends by stepper motors::

        Th1 phi1'' = -c1 (phi1 - phim1) - c2 (phi1 - phi2) - d1 phi1'
        Th2 phi2'' = -c2 (phi2 - phi1)  - c3 (phi2 - phi3) - d2 phi2'
        Th3 phi3'' = -c3 (phi3 - phi2)  - c4 (phi3 - phim2) - d3 phi3'
        phim_i'    = (u_i - phim_i) / tau

    with ``c = [2.697, 2.66, 3.05, 2.86]e-3``, ``d = [6.78, 8.01, 8.82]e-5``,
    ``Th1 = Th2 = Th3 = 2.25e-4``. State ``x = [phi1, phi2, phi3, phi1', phi2', phi3', phim1,
    phim2]`` (8), input ``u`` = the two motor angle set-points with limits ``[-0.7, 0.7]``,
    output ``y`` = the three disc angles (``D = 0``).

    The default initial state puts all three discs at 10 rad with zero velocities and the
    motors at 0 rad (the paper's "discs start at 10 rad").

    Measured at ``dt = 0.1``, ``tau = 0.01``: the continuous model has three lightly damped
    pairs ``-0.176 +- 2.689j``, ``-0.170 +- 4.984j``, ``-0.179 +- 6.579j`` and the motor poles
    at ``-1/tau = -100``; the discrete model has ``|eig| = 0.98229, 0.98259, 0.98311`` (each
    twice), matching the 0.982-0.983 of Fiedler's ``sys_dc.mat``, and two motor poles at
    ``exp(-dt/tau) = 4.54e-5`` (Fiedler's model has exact zeros there: it stores the previous
    input as state).

    Parameters
    ----------
    dt : float, optional
        Sampling time in seconds (default 0.1).
    tau : float, optional
        Motor time constant in seconds (default 0.01).
    discrete : bool, optional
        ``True`` (default): the step is the exact zero-order-hold discretisation
        ``exp([[A, B], [0, 0]] dt)`` evaluated with ``scipy.linalg.expm``. ``False``: the step
        integrates the continuous ODE with CasADi's cvodes (same model up to ~1e-10; slower, for
        checking the discretisation or as a template for nonlinear variants).
    x0 : array_like, shape (8,), optional
        Initial state; defaults to ``[10, 10, 10, 0, 0, 0, 0, 0]``.

    Returns
    -------
    Plant
        ``nx = 8``, ``nu = 2``, ``ny = 3``; ``matrices`` holds the ZOH ``(A, B, C, D)`` in both
        modes.

    Examples
    --------
    >>> p = triple_mass_spring()
    >>> p.nx, p.nu, p.ny, p.u_max.tolist()
    (8, 2, 3, [0.7, 0.7])
    >>> np.round(np.sort(np.abs(np.linalg.eigvals(p.matrices[0]))), 4).tolist()
    [0.0, 0.0, 0.9823, 0.9823, 0.9826, 0.9826, 0.9831, 0.9831]
    """
    for label, value in (("dt", dt), ("tau", tau)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise TypeError(f"{label} must be a positive real number, got {value!r}.")
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{label} must be a positive finite number of seconds, got {value!r}.")
    if not isinstance(discrete, (bool, np.bool_)):
        raise TypeError(f"discrete must be a bool, got {type(discrete).__name__}.")
    dt, tau = float(dt), float(tau)
    if x0 is None:
        x0 = np.array([10.0, 10.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    Ac, Bc, C = _triple_mass_spring_ct(tau)
    Ad, Bd = _zoh(Ac, Bc, dt)
    D = np.zeros((3, 2))
    limits = {"u_min": -_MOTOR_LIMIT, "u_max": _MOTOR_LIMIT}
    if discrete:
        return from_matrices(Ad, Bd, C, D, dt=dt, x0=x0, name="triple_mass_spring", **limits)

    plant = from_ode(
        lambda x, u: Ac @ x + Bc @ u,
        lambda x: C @ x,
        nx=8,
        nu=2,
        dt=dt,
        x0=x0,
        integrator="cvodes",
        name="triple_mass_spring_ode",
        **limits,
    )
    # Same model as the ZOH matrices, so model-based comparisons still have exact matrices.
    return dataclasses.replace(plant, matrices=(Ad, Bd, C, D))
