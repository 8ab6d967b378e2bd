"""The zoo: the example systems of other DeePC projects, with their data and settings.

Each builder returns a :class:`ZooCase`: the plant (LTI, with its matrices), a seeded data
set ``(u, y)`` generated the way the peer collects it, and the DeePC settings of the case in
this project's convention (no factor ½; ``Q``, ``R`` on every plan step; ``λ_g‖g‖`` and
``λ_y`` on the output slack). Where a peer's problem has a term the library cannot express
yet, the case names it in ``unsupported`` and carries the nearest supported setting (said
in ``notes``): a hard past window becomes ``reg_y="l1"`` with a large ``λ_y`` (an exact
penalty), "no g regularizer" a tiny ``ℓ2`` weight, and rate limits or a ``u_ini`` slack are
left out.

The peers' cases (``shared/zoo/SYSTEMS.md``): :func:`pulley`, :func:`pulley_long`,
:func:`two_tank`, :func:`linear_3x3`, :func:`coupled_masses`, and do-mpc's
:func:`oscillating_masses`. Cases of this project that stress the library:
:func:`chain_scale` (p = 6, T = 1200, N = 50), :func:`rocket_like` (m = 3, p = 6, T = 225,
T_ini = 1, ill-conditioned data), :func:`unstable_feedback` (an open-loop unstable plant with
closed-loop data), :func:`at_rest` and :func:`tiny_windows` (windows at or near zero) and
:func:`infeasible_3x3` (bounds no trajectory of the plant meets).

Examples
--------
>>> from plants.zoo import pulley
>>> case = pulley(T=50, noisy=False, seed=0)
>>> case.u.shape, case.y.shape, case.T_ini, case.horizon
((50, 1), (50, 1), 4, 10)
>>> sorted(case.deepc_kwargs())[:4]
['Q', 'R', 'T_ini', 'horizon']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

from .constructors import from_matrices
from .data import collect_data
from .noise import GaussianNoise, NoiseModel
from .plant import Plant

__all__ = [
    "ZooCase",
    "CASES",
    "build",
    "pulley_plant",
    "coupled_masses_plant",
    "pulley",
    "pulley_long",
    "two_tank",
    "linear_3x3",
    "coupled_masses",
    "oscillating_masses",
    "chain_scale",
    "rocket_like",
    "unstable_feedback",
    "at_rest",
    "tiny_windows",
    "infeasible_3x3",
    "replay_windows",
    "hankel_condition",
]


@dataclass
class ZooCase:
    """One zoo case: plant, data and DeePC settings.

    Attributes
    ----------
    name : str
        Case name (the key of :data:`CASES` plus a variant suffix).
    plant : Plant
        The plant, LTI with ``plant.matrices = (A, B, C, D)``.
    u, y : ndarray (T, m), (T, p)
        The data the controller is built on.
    T_ini, horizon : int
        Past window and prediction horizon.
    Q, R : float or ndarray
        Output and input weights.
    reg_g : str
        The peer's regularizer (or its nearest supported one).
    lambda_g : dict of str to float
        ``λ_g`` per regularizer to run the case with; ``reg_g`` is the first key.
    reg_y : str
        Output-slack regularizer.
    lambda_y : float
        Output-slack weight.
    u_min, u_max, y_min, y_max : float, ndarray or None
        Box bounds on every plan step.
    reference : ndarray (K, p)
        Output reference of the closed loop, row ``t`` for step ``t`` (held after its end).
    x0 : ndarray (nx,)
        Initial state of the closed loop.
    steps : int
        Length of the case's closed loop.
    noise : NoiseModel or None
        Output-measurement noise of the closed loop (None: none).
    windows : list of tuple, optional
        Explicit ``(u_ini, y_ini, y_ref)`` windows of the case (the near-zero cases); empty
        when the windows are replayed from data (:func:`replay_windows`).
    unsupported : tuple of str
        Terms of the peer's problem the library does not have yet (``"du_max"``,
        ``"hard_past_window"``, ``"u_ini_slack"``, ``"no_g_regularizer"``,
        ``"low_rank_hankel"``); the case runs without them, as ``notes`` says.
    expect : {"solved", "infeasible"}
        What a correct controller reports on every window of the case.
    notes : str
        Source and the substitutions made.
    """

    name: str
    plant: Plant
    u: np.ndarray
    y: np.ndarray
    T_ini: int
    horizon: int
    Q: float | np.ndarray
    R: float | np.ndarray
    reg_g: str
    lambda_g: dict
    reg_y: str
    lambda_y: float
    u_min: float | np.ndarray | None = None
    u_max: float | np.ndarray | None = None
    y_min: float | np.ndarray | None = None
    y_max: float | np.ndarray | None = None
    reference: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))
    x0: np.ndarray | None = None
    steps: int = 100
    noise: NoiseModel | None = None
    windows: list = field(default_factory=list)
    unsupported: tuple = ()
    expect: str = "solved"
    notes: str = ""

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.u.shape[1]

    @property
    def p(self) -> int:
        """Number of outputs."""
        return self.y.shape[1]

    @property
    def T(self) -> int:
        """Number of data samples."""
        return self.u.shape[0]

    def deepc_kwargs(self, reg_g: str | None = None) -> dict:
        """Keyword arguments of ``deepc_casadi.DeePC`` for this case.

        Parameters
        ----------
        reg_g : str, optional
            One of the keys of :attr:`lambda_g` (default: the case's own :attr:`reg_g`).

        Returns
        -------
        dict
            ``u_data``, ``y_data``, ``T_ini``, ``horizon``, ``Q``, ``R``, ``reg_g``,
            ``lambda_g``, ``reg_y``, ``lambda_y`` and the bounds.

        Raises
        ------
        ValueError
            If ``reg_g`` is not one the case has a ``λ_g`` for.
        """
        reg = self.reg_g if reg_g is None else reg_g
        if reg not in self.lambda_g:
            raise ValueError(f"reg_g must be one of {tuple(self.lambda_g)}, got {reg_g!r}")
        return {
            "u_data": self.u,
            "y_data": self.y,
            "T_ini": self.T_ini,
            "horizon": self.horizon,
            "Q": self.Q,
            "R": self.R,
            "reg_g": reg,
            "lambda_g": float(self.lambda_g[reg]),
            "reg_y": self.reg_y,
            "lambda_y": float(self.lambda_y),
            "u_min": self.u_min,
            "u_max": self.u_max,
            "y_min": self.y_min,
            "y_max": self.y_max,
        }

    def reference_at(self, t: int) -> np.ndarray:
        """The ``(horizon, p)`` reference of a solve at step ``t`` (rows past the end held).

        Parameters
        ----------
        t : int
            Step index.

        Returns
        -------
        ndarray (horizon, p)
        """
        idx = np.minimum(np.arange(t, t + self.horizon), self.reference.shape[0] - 1)
        return self.reference[idx]


def _rng(seed) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _noise(std: float, noisy: bool) -> NoiseModel | None:
    return GaussianNoise(std**2) if noisy and std > 0 else None


def _held(r, p: int, steps: int) -> np.ndarray:
    return np.tile(np.broadcast_to(np.asarray(r, dtype=float), (p,)), (steps, 1))


# ------------------------------------------------------------------ the peers' plants
def pulley_plant() -> Plant:
    """PyDeePC's pulley: ``(0.28261 z + 0.50666) / (z⁴ − 1.41833 z³ + 1.58939 z² − 1.31608 z
    + 0.88642)``, dt = 0.05 s, realised in controllable canonical form (n = 4).

    Returns
    -------
    Plant
        SISO, ``nx = 4``.
    """
    num = [0.28261, 0.50666]
    den = [1.0, -1.41833, 1.58939, -1.31608, 0.88642]
    A, B, C, D = scipy.signal.tf2ss(num, den)
    return from_matrices(A, B, C, D, dt=0.05, name="pulley")


def pulley(T: int = 500, *, noisy: bool = True, seed=0, steps: int = 100) -> ZooCase:
    """PyDeePC's pulley example: T = 50 or 500, T_ini = 4, N = 10, Q = 1e3, R = 0.1,
    y_ref = 1, ℓ1 λ_g = 1, ℓ1 λ_y = 1, no bounds; data ``u ~ N(0, 1)``, output noise
    ``N(0, 0.01²)`` (none with ``noisy=False``).

    Parameters
    ----------
    T : int
        Data length (the peer runs 50 and 500).
    noisy : bool
        Output noise on the data and in the closed loop.
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    plant = pulley_plant()
    noise = _noise(0.01, noisy)
    u, y = collect_data(plant, T=T, variance=1.0, noise=noise, seed=seed)
    return ZooCase(
        name=f"pulley-T{T}" + ("" if noisy else "-clean"),
        plant=plant,
        u=u,
        y=y,
        T_ini=4,
        horizon=10,
        Q=1e3,
        R=0.1,
        reg_g="l1",
        lambda_g={"l1": 1.0, "l2": 1.0},
        reg_y="l1",
        lambda_y=1.0,
        reference=_held(1.0, 1, steps),
        x0=np.zeros(4),
        steps=steps,
        noise=noise,
        notes="PyDeePC examples/ (pulley); the l2 row is ours (λ_g = 1)",
    )


def pulley_long(*, noisy: bool = True, seed=0, steps: int = 100) -> ZooCase:
    """PyDeePC's long pulley run: T = 1000, T_ini = 4, N = 100, ℓ1 λ_g = 20, a hard past
    window (here ``reg_y="l1"`` with λ_y = 1e6, an exact penalty).

    Parameters
    ----------
    noisy : bool
        Output noise ``N(0, 0.01²)`` on the data and in the closed loop.
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    base = pulley(T=1000, noisy=noisy, seed=seed, steps=steps)
    return dataclasses.replace(
        base,
        name="pulley-long" + ("" if noisy else "-clean"),
        horizon=100,
        lambda_g={"l1": 20.0, "l2": 20.0},
        lambda_y=1e6,
        reference=_held(1.0, 1, steps + 100),
        unsupported=("hard_past_window", "low_rank_hankel"),
        notes="PyDeePC (pulley, long horizon); hard past window -> l1 λ_y = 1e6; the "
        "notebook's low-rank (99 % variance) Hankel variant is not expressible",
    )


def two_tank(*, noisy: bool = True, seed=0, steps: int = 60) -> ZooCase:
    """PyDeePC's two-tank system: T = 300, T_ini = 2, N = 50, Q = 1, R = 0, y_ref = [1, 1],
    ℓ1 λ_g = 2, hard past window (ℓ1 λ_y = 1e6), ``|u| ≤ 1``; data ``u ~ N(0, 1)`` (not
    clipped), output noise ``N(0, 0.01²)``.

    Parameters
    ----------
    noisy : bool
        Output noise on the data and in the closed loop.
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    A = np.array([[0.70469, 0.0], [0.24664, 0.70469]])
    B = np.array([[0.75937, 0.75937], [0.12515, 0.0]])
    plant = from_matrices(A, B, np.eye(2), np.zeros((2, 2)), dt=1.0, name="two_tank")
    noise = _noise(0.01, noisy)
    u, y = collect_data(plant, T=300, variance=1.0, noise=noise, seed=seed)
    return ZooCase(
        name="two-tank" + ("" if noisy else "-clean"),
        plant=plant,
        u=u,
        y=y,
        T_ini=2,
        horizon=50,
        Q=1.0,
        R=0.0,
        reg_g="l1",
        lambda_g={"l1": 2.0, "l2": 2.0},
        reg_y="l1",
        lambda_y=1e6,
        u_min=-1.0,
        u_max=1.0,
        reference=_held(1.0, 2, steps + 50),
        x0=np.zeros(2),
        steps=steps,
        noise=noise,
        unsupported=("hard_past_window",),
        notes="PyDeePC (two-tank); hard past window -> l1 λ_y = 1e6",
    )


def _recht() -> Plant:
    A = np.array([[1.01, 0.01, 0.0], [0.01, 1.01, 0.01], [0.0, 0.01, 1.01]])
    return from_matrices(A, np.eye(3), np.eye(3), np.zeros((3, 3)), dt=1.0, name="recht_3x3")


def _recorded_3x3(seed, noisy: bool):
    """Our stand-in for DeePC-Hunt's recorded data: ``u ~ N(0, 1)`` from a random state
    (seeded), T = (m+1)(T_ini+N+n) − 1 = 67, plus ``0.1·U(0, 1)`` on the stored u and y."""
    plant = _recht()
    rng = _rng(seed)
    T = 4 * (4 + 10 + 3) - 1
    x0 = rng.uniform(-1.0, 1.0, 3)
    u = rng.standard_normal((T, 3))
    _, y = plant.simulate_open_loop(u, x0=x0)
    if noisy:
        u = u + 0.1 * rng.uniform(0.0, 1.0, u.shape)
        y = y + 0.1 * rng.uniform(0.0, 1.0, y.shape)
    return plant, u, y


def linear_3x3(*, noisy: bool = True, seed=0, steps: int = 40) -> ZooCase:
    """DeePC-Hunt's linear example (the Recht system, unstable): T = 67, T_ini = 4, N = 10,
    Q = 50 I, R = 2 I, y_ref = 0, ``|u| ≤ 5``, ``|y| ≤ 10``; ℓ2 slack on y_ini with λ_y = 1.

    The peer has no g regularizer and a second ℓ2 slack on u_ini (λ_u = 1): neither exists
    here, so the case runs ``reg_g="l2"`` with λ_g = 1e-6 and a hard u_ini. Its data (the
    peer's recording) are replaced by our seeded run, with the peer's ``0.1·U(0, 1)`` noise on
    u and y.

    Parameters
    ----------
    noisy : bool
        The uniform noise on the stored data (the closed loop is measured without noise).
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    plant, u, y = _recorded_3x3(seed, noisy)
    return ZooCase(
        name="linear-3x3" + ("" if noisy else "-clean"),
        plant=plant,
        u=u,
        y=y,
        T_ini=4,
        horizon=10,
        Q=50.0,
        R=2.0,
        reg_g="l2",
        lambda_g={"l2": 1e-6, "l1": 1e-3},
        reg_y="l2",
        lambda_y=1.0,
        u_min=-5.0,
        u_max=5.0,
        y_min=-10.0,
        y_max=10.0,
        reference=_held(0.0, 3, steps),
        x0=np.array([2.0, -1.5, 1.0]),
        steps=steps,
        unsupported=("no_g_regularizer", "u_ini_slack"),
        notes="DeePC-Hunt examples/linear_deepc.ipynb; no g regularizer -> l2 λ_g = 1e-6; "
        "u_ini slack dropped (hard u_ini); data: our seeded run + 0.1·U(0,1) on u and y",
    )


def infeasible_3x3(*, seed=0) -> ZooCase:
    """The 3x3 case with bounds that pin every planned ``u`` to 5 and ``y`` to 10: no
    trajectory of the plant does that (``A·10 + 5 ≠ 10``), so every window is infeasible.

    Parameters
    ----------
    seed : int or Generator
        Seed of the data.

    Returns
    -------
    ZooCase
        ``expect="infeasible"``.
    """
    base = linear_3x3(noisy=True, seed=seed, steps=10)
    return dataclasses.replace(
        base,
        name="infeasible-3x3",
        lambda_g={"l2": 1e-6, "l1": 1e-3},
        u_min=5.0,
        u_max=5.0,
        y_min=10.0,
        y_max=10.0,
        expect="infeasible",
        notes="linear-3x3 with u_min = u_max = 5, y_min = y_max = 10 (SYSTEMS.md)",
    )


def coupled_masses_plant(Ts: float = 0.05) -> Plant:
    """DeePC-Sandbox's two coupled masses: state ``[x1, v1, x2, v2]``, forward Euler with
    ``Ts``, m1 = m2 = 1, k1 = k2 = 2, k12 = 1, c1 = c2 = 0.3, c12 = 0.1, each mass driven by
    its own force, ``y = x`` (p = 4).

    Parameters
    ----------
    Ts : float
        Sample time (s).

    Returns
    -------
    Plant
        ``nx = ny = 4``, ``nu = 2``.
    """
    m1 = m2 = 1.0
    k1 = k2 = 2.0
    k12 = 1.0
    c1 = c2 = 0.3
    c12 = 0.1
    Ac = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-(k1 + k12) / m1, -(c1 + c12) / m1, k12 / m1, c12 / m1],
            [0.0, 0.0, 0.0, 1.0],
            [k12 / m2, c12 / m2, -(k2 + k12) / m2, -(c2 + c12) / m2],
        ]
    )
    Bc = np.array([[0.0, 0.0], [1.0 / m1, 0.0], [0.0, 0.0], [0.0, 1.0 / m2]])
    A = np.eye(4) + Ts * Ac
    B = Ts * Bc
    return from_matrices(A, B, np.eye(4), np.zeros((4, 2)), dt=Ts, name="coupled_masses")


def _mass_reference(steps: int, horizon: int) -> np.ndarray:
    """At rest on 0 for the first 100 steps, then position steps (velocities 0)."""
    K = steps + horizon
    r = np.zeros((K, 4))
    r[100:, 0], r[100:, 2] = 1.0, -0.5
    r[300:, 0], r[300:, 2] = -0.5, 0.5
    return r


def coupled_masses(*, noisy: bool = True, seed=0, steps: int = 600) -> ZooCase:
    """DeePC-Sandbox's coupled masses: T = 600, T_ini = 4, N = 20, Q = diag(20, 1, 20, 1),
    R = 0.1, ℓ2 λ_g = 10, ℓ1 λ_y = 1e4, ``|u| ≤ 5``; the peer's ``|Δu| ≤ 2`` is left out.
    Data: a random binary input ±1 and output noise ``N(0, 1e-3²)`` (none with
    ``noisy=False``). The closed loop starts at rest on its reference for 100 steps, then
    follows position steps.

    Parameters
    ----------
    noisy : bool
        Output noise on the data and in the closed loop.
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    plant = coupled_masses_plant()
    noise = _noise(1e-3, noisy)
    u, y = collect_data(plant, T=600, excitation="prbs", variance=1.0, noise=noise, seed=seed)
    return ZooCase(
        name="coupled-masses" + ("" if noisy else "-clean"),
        plant=plant,
        u=u,
        y=y,
        T_ini=4,
        horizon=20,
        Q=np.array([20.0, 1.0, 20.0, 1.0]),
        R=0.1,
        reg_g="l2",
        lambda_g={"l2": 10.0, "l1": 10.0},
        reg_y="l1",
        lambda_y=1e4,
        u_min=-5.0,
        u_max=5.0,
        reference=_mass_reference(steps, 20),
        x0=np.zeros(4),
        steps=steps,
        noise=noise,
        unsupported=("du_max",),
        notes="DeePC-Sandbox plants/coupled_masses.py; |Δu| <= 2 dropped; the l1 row is ours",
    )


def oscillating_masses(*, noisy: bool = True, seed=0, steps: int = 60) -> ZooCase:
    """do-mpc's ``oscillating_masses_discrete`` as a DeePC case: its A (4x4), B (4x1),
    ``y = x``; T = 200, T_ini = 4, N = 8, Q = I (do-mpc's ``sum x²``), R = 1e-4 (do-mpc
    penalises Δu by 1e-4; here u itself), ``|u| ≤ 0.5``, ``|y| ≤ [4, 10, 4, 10]``; ℓ1
    λ_g = 1, ℓ1 λ_y = 1e3; data ``u ~ U(−0.5, 0.5)``, output noise ``N(0, 0.01²)``.

    Parameters
    ----------
    noisy : bool
        Output noise on the data and in the closed loop.
    seed : int or Generator
        Seed of the data and of the initial state.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    A = np.array(
        [
            [0.763, 0.460, 0.115, 0.020],
            [-0.899, 0.763, 0.420, 0.115],
            [0.115, 0.020, 0.763, 0.460],
            [0.420, 0.115, -0.899, 0.763],
        ]
    )
    B = np.array([[0.014], [0.063], [0.221], [0.367]])
    plant = from_matrices(A, B, np.eye(4), np.zeros((4, 1)), dt=0.5, name="oscillating_masses")
    noise = _noise(0.01, noisy)
    rng = _rng(seed)
    u, y = collect_data(plant, T=200, excitation="uniform", variance=1 / 12, noise=noise, seed=rng)
    ymax = np.array([4.0, 10.0, 4.0, 10.0])
    return ZooCase(
        name="oscillating-masses" + ("" if noisy else "-clean"),
        plant=plant,
        u=u,
        y=y,
        T_ini=4,
        horizon=8,
        Q=1.0,
        R=1e-4,
        reg_g="l1",
        lambda_g={"l1": 1.0, "l2": 1.0},
        reg_y="l1",
        lambda_y=1e3,
        u_min=-0.5,
        u_max=0.5,
        y_min=-ymax,
        y_max=ymax,
        reference=_held(0.0, 4, steps),
        x0=rng.uniform(-1.0, 1.0, 4),
        steps=steps,
        noise=noise,
        notes="do-mpc examples/oscillating_masses_discrete (the issue's do-mpc case); "
        "rterm on Δu -> R on u",
    )


# ------------------------------------------------------------------ our stress cases
def _zoh(Ac: np.ndarray, Bc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    nx, nu = Bc.shape
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx], M[:nx, nx:] = Ac, Bc
    E = scipy.linalg.expm(M * dt)
    return E[:nx, :nx], E[:nx, nx:]


def chain_scale(*, noisy: bool = True, seed=0, steps: int = 60) -> ZooCase:
    """Scale: a chain of three masses (m = 1, springs 1, dampers 0.2, zero-order hold
    dt = 0.1), forces on masses 1 and 3, all six positions and velocities measured (m = 2,
    p = 6); T = 1200, T_ini = 3, N = 50, Q = 10, R = 0.1, ``|u| ≤ 2``; ℓ1 λ_g = 1, ℓ1
    λ_y = 1e4. Data ``u ~ N(0, 1)``, output noise ``N(0, 1e-3²)``; the reference moves the
    masses to ±0.5.

    Parameters
    ----------
    noisy : bool
        Output noise on the data and in the closed loop.
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    k, c = 1.0, 0.2
    K = np.array([[2 * k, -k, 0.0], [-k, 2 * k, -k], [0.0, -k, 2 * k]])
    Ac = np.block([[np.zeros((3, 3)), np.eye(3)], [-K, -c / k * K]])
    Bc = np.zeros((6, 2))
    Bc[3, 0] = Bc[5, 1] = 1.0
    A, B = _zoh(Ac, Bc, 0.1)
    plant = from_matrices(A, B, np.eye(6), np.zeros((6, 2)), dt=0.1, name="mass_chain")
    noise = _noise(1e-3, noisy)
    u, y = collect_data(plant, T=1200, variance=1.0, noise=noise, seed=seed)
    r = np.array([0.5, 0.0, -0.5, 0.0, 0.0, 0.0])
    return ZooCase(
        name="chain-scale" + ("" if noisy else "-clean"),
        plant=plant,
        u=u,
        y=y,
        T_ini=3,
        horizon=50,
        Q=10.0,
        R=0.1,
        reg_g="l1",
        lambda_g={"l1": 1.0, "l2": 1.0},
        reg_y="l1",
        lambda_y=1e4,
        u_min=-2.0,
        u_max=2.0,
        reference=_held(r, 6, steps + 50),
        x0=np.zeros(6),
        steps=steps,
        noise=noise,
        notes="ours: scale (p = 6, T = 1200, N = 50)",
    )


def rocket_like(*, seed=0, steps: int = 60) -> ZooCase:
    """Conditioning: DeePC-Hunt's rocket shape (m = 3, p = 6, T = 225, T_ini = 1, N = 10).

    A planar lander linearised at hover (state ``[x, y, θ, ẋ, ẏ, θ̇]``, inputs main thrust,
    side thrust and nozzle angle; forward Euler dt = 1/60 s) is excited with ``u ~ N(0, 1)``
    and measured with output noise ``N(0, (1.6e-8)²)``: the noise-free Hankel matrix is rank
    deficient, and this noise level puts its condition number at ~5e9
    (:func:`hankel_condition`), DeePC-Hunt's figure. Q = diag(1, 1, 10, 0.1, 0.1, 0.1),
    R = 0.01, ``|u| ≤ 2``, ``|y| ≤ 5``; ℓ1 λ_g = 1, ℓ1 λ_y = 1e4. The reference holds the
    lander at (0.2, 0.5).

    Parameters
    ----------
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    dt = 1.0 / 60.0
    g, mass, inertia, arm = 9.81, 1.0, 0.5, 0.5
    Ac = np.zeros((6, 6))
    Ac[0:3, 3:6] = np.eye(3)
    Ac[3, 2] = -g  # a tilt turns the thrust that balances gravity sideways
    Bc = np.zeros((6, 3))
    Bc[4, 0] = 1.0 / mass
    Bc[3, 1] = 1.0 / mass
    Bc[5, 1] = arm / inertia
    Bc[3, 2] = -g
    Bc[5, 2] = -arm * g * mass / inertia
    A, B = np.eye(6) + dt * Ac, dt * Bc
    plant = from_matrices(A, B, np.eye(6), np.zeros((6, 3)), dt=dt, name="rocket_like")
    noise = GaussianNoise((1.6e-8) ** 2)
    u, y = collect_data(plant, T=225, variance=1.0, noise=noise, seed=seed)
    r = np.array([0.2, 0.5, 0.0, 0.0, 0.0, 0.0])
    return ZooCase(
        name="rocket-like",
        plant=plant,
        u=u,
        y=y,
        T_ini=1,
        horizon=10,
        Q=np.array([1.0, 1.0, 10.0, 0.1, 0.1, 0.1]),
        R=0.01,
        reg_g="l1",
        lambda_g={"l1": 1.0, "l2": 1.0},
        reg_y="l1",
        lambda_y=1e4,
        u_min=-2.0,
        u_max=2.0,
        y_min=-5.0,
        y_max=5.0,
        reference=_held(r, 6, steps),
        x0=np.zeros(6),
        steps=steps,
        noise=noise,
        notes="ours, shaped after DeePC-Hunt's rocket (m = 3, p = 6, T = 225, T_ini = 1, "
        "N = 10, data condition ~5e9)",
    )


def unstable_feedback(*, noisy: bool = True, seed=0, steps: int = 80) -> ZooCase:
    """An open-loop unstable 2x2 plant (eigenvalues 1.08 and 0.9) whose data come from a
    stabilising feedback ``u = −K y + e`` (``e ~ N(0, 1)``), the way data of an unstable
    plant are collected; T = 300, T_ini = 3, N = 15, Q = 10, R = 1, ``|u| ≤ 3``; ℓ2
    λ_g = 0.1, ℓ1 λ_y = 1e4; regulate from ``x0 = [1, −1]`` to 0.

    Parameters
    ----------
    noisy : bool
        Output noise ``N(0, 0.01²)`` on the data and in the closed loop.
    seed : int or Generator
        Seed of the data.
    steps : int
        Closed-loop length.

    Returns
    -------
    ZooCase
    """
    A = np.array([[1.08, 0.2], [0.0, 0.9]])
    B = np.array([[0.5, 0.0], [0.2, 1.0]])
    C = np.array([[1.0, 0.0], [0.3, 1.0]])
    plant = from_matrices(A, B, C, np.zeros((2, 2)), dt=0.1, name="unstable_2x2")
    rng = _rng(seed)
    T = 300
    # y = C x; u = -K y moves the unstable eigenvalue inside the unit circle
    K = np.linalg.solve(B, A - 0.5 * np.eye(2)) @ np.linalg.inv(C)
    x = np.zeros(2)
    u, y = np.zeros((T, 2)), np.zeros((T, 2))
    std = 0.01 if noisy else 0.0
    for t in range(T):
        y[t] = C @ x + std * rng.standard_normal(2)
        u[t] = -K @ y[t] + rng.standard_normal(2)
        x = A @ x + B @ u[t]
    return ZooCase(
        name="unstable-2x2" + ("" if noisy else "-clean"),
        plant=plant,
        u=u,
        y=y,
        T_ini=3,
        horizon=15,
        Q=10.0,
        R=1.0,
        reg_g="l2",
        lambda_g={"l2": 0.1, "l1": 0.1},
        reg_y="l1",
        lambda_y=1e4,
        u_min=-3.0,
        u_max=3.0,
        reference=_held(0.0, 2, steps),
        x0=np.array([1.0, -1.0]),
        steps=steps,
        noise=_noise(0.01, noisy),
        notes="ours: unstable plant, closed-loop data",
    )


def at_rest(*, seed=0, offsets=(0.0, 1e-12, 1e-9)) -> ZooCase:
    """Coupled masses (noise-free data) at rest on their reference: ``u_ini = 0``, ``y_ini``
    = ``offsets`` (0 and tiny constants), ``y_ref = 0``, ``reg_y="l1"``. The optimum is
    ``u = 0`` with cost ~0 (exactly 0 at offset 0).

    Parameters
    ----------
    seed : int or Generator
        Seed of the data.
    offsets : sequence of float
        Constant ``y_ini`` entries of the windows.

    Returns
    -------
    ZooCase
        With explicit ``windows``; ``λ_g`` for ``l1``, ``l2`` and ``projection``.
    """
    base = coupled_masses(noisy=False, seed=seed, steps=100)
    Ti, N = base.T_ini, base.horizon
    windows = [(np.zeros((Ti, 2)), np.full((Ti, 4), float(e)), np.zeros((N, 4))) for e in offsets]
    return dataclasses.replace(
        base,
        name="at-rest",
        lambda_g={"l2": 10.0, "l1": 10.0, "projection": 10.0},
        reference=_held(0.0, 4, 100 + N),
        windows=windows,
        notes="coupled masses, noise-free, at rest on the reference (SYSTEMS.md); closed "
        "loop = its first 100 steps",
    )


def tiny_windows(*, seed=0, scales=(1e-9, 1e-7, 1e-5, 1e-4)) -> ZooCase:
    """Past windows of size 1e-9 … 1e-4 on unit-scale data, ℓ1/ℓ1: the free response of the
    coupled masses (noise-free data) from a state of that size, ``u_ini = 0``, ``y_ref = 0``.

    Parameters
    ----------
    seed : int or Generator
        Seed of the data and of the small states.
    scales : sequence of float
        ``max|y_ini|`` of the windows.

    Returns
    -------
    ZooCase
        With explicit ``windows`` (one per scale), ``reg_g="l1"``, ``reg_y="l1"``.
    """
    base = coupled_masses(noisy=False, seed=seed, steps=100)
    rng = _rng(seed)
    A, _, C, _ = base.plant.matrices
    Ti, N = base.T_ini, base.horizon
    windows = []
    for s in scales:
        x = s * rng.uniform(-1.0, 1.0, 4)
        y = np.zeros((Ti, 4))
        for t in range(Ti):
            y[t] = C @ x
            x = A @ x
        # the free response is linear in the state: scaled to max|y_ini| = s exactly
        windows.append((np.zeros((Ti, 2)), y * (s / np.abs(y).max()), np.zeros((N, 4))))
    return dataclasses.replace(
        base,
        name="tiny-windows",
        reg_g="l1",
        lambda_g={"l1": 10.0, "l2": 10.0},
        reg_y="l1",
        reference=_held(0.0, 4, 100 + N),
        x0=np.array([1e-6, 0.0, -1e-6, 0.0]),
        windows=windows,
        notes="coupled masses, noise-free, y_ini of size 1e-9..1e-4, l1/l1 (SYSTEMS.md); "
        "closed loop from a state of size 1e-6",
    )


# ------------------------------------------------------------------ helpers
def closed_loop(case: ZooCase, steps: int, policy, seed=3) -> tuple[np.ndarray, np.ndarray]:
    """The case's plant in closed loop with ``policy`` (the benchmarks' closed loops).

    ``T_ini`` samples at zero input first; then at each step ``k`` the measured output
    (with the case's noise) closes the window ``(u_ini, y_ini, y_ref)`` given to
    ``policy(k, window)``, which returns the input to apply.

    Parameters
    ----------
    case : ZooCase
        The case (its linear plant's matrices, ``x0``, noise and reference).
    steps : int
        Controlled steps.
    policy : callable
        ``policy(k, (u_ini (T_ini, m), y_ini (T_ini, p), y_ref (horizon, p))) -> u (m,)``.
    seed : int or Generator
        Seed of the measurement noise.

    Returns
    -------
    u, y : ndarray
        Inputs ``(steps + T_ini, m)`` and measured outputs ``(steps + T_ini, p)``.
    """
    A, B, C, _ = case.plant.matrices
    rng = _rng(seed)
    Ti = case.T_ini
    x = np.asarray(case.x0, dtype=float).copy()
    us, ys = np.zeros((steps + Ti, case.m)), np.zeros((steps + Ti, case.p))
    for t in range(steps + Ti):
        ys[t] = C @ x
        if case.noise is not None:
            ys[t] += case.noise.sample(1, case.p, case.plant.dt, rng)[0]
        if t >= Ti:
            us[t] = policy(t - Ti, (us[t - Ti : t], ys[t - Ti : t], case.reference_at(t - Ti)))
        x = A @ x + B @ us[t]
    return us, ys


def replay_windows(case: ZooCase, k: int, seed=1) -> list:
    """``k`` windows ``(u_ini, y_ini, y_ref)`` of a fresh open-loop run of the case's plant.

    The run has the data's input law (fitted: the empirical standard deviation of
    ``case.u``, Gaussian) and the case's measurement noise; windows are taken at random
    times, each with the case's reference at step 0. Cases with explicit windows return
    those (the first ``k``).

    Parameters
    ----------
    case : ZooCase
        The case.
    k : int
        Number of windows.
    seed : int or Generator
        Seed of the run and of the window times.

    Returns
    -------
    list of tuple of ndarray
        ``(u_ini (T_ini, m), y_ini (T_ini, p), y_ref (horizon, p))``.
    """
    if case.windows:
        return list(case.windows[:k])
    rng = _rng(seed)
    Ti = case.T_ini
    T = max(4 * k + Ti + 10, 200)
    std = np.std(case.u, axis=0)
    u = std * rng.standard_normal((T, case.m))
    if case.u_min is not None:
        u = np.clip(u, case.u_min, case.u_max)
    A, B, C, D = case.plant.matrices
    x, y = np.zeros(A.shape[0]), np.zeros((T, case.p))
    for t in range(T):
        y[t] = C @ x + D @ u[t]
        x = A @ x + B @ u[t]
        if np.abs(x).max() > 1e6:  # an unstable plant run open loop: restart at rest
            x = np.zeros_like(x)
    if case.noise is not None:
        y = y + case.noise.sample(T, case.p, case.plant.dt, rng)
    times = rng.choice(np.arange(Ti, T), size=k, replace=False)
    return [(u[t - Ti : t].copy(), y[t - Ti : t].copy(), case.reference_at(0)) for t in times]


def hankel_condition(case: ZooCase) -> float:
    """2-norm condition number of the stacked Hankel matrix ``[Up; Yp; Uf; Yf]`` of the data.

    Parameters
    ----------
    case : ZooCase
        The case.

    Returns
    -------
    float
        ``σ_max / σ_min`` (inf when the matrix is rank deficient in floating point).
    """
    L = case.T_ini + case.horizon
    cols = case.T - L + 1
    H = np.vstack(
        [
            np.vstack([case.u[j : j + cols].T for j in range(L)]),
            np.vstack([case.y[j : j + cols].T for j in range(L)]),
        ]
    )
    s = np.linalg.svd(H, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


#: builders by case name (call with keyword arguments; every one takes ``seed``)
CASES: dict[str, Callable[..., ZooCase]] = {
    "pulley": pulley,
    "pulley-long": pulley_long,
    "two-tank": two_tank,
    "linear-3x3": linear_3x3,
    "coupled-masses": coupled_masses,
    "oscillating-masses": oscillating_masses,
    "chain-scale": chain_scale,
    "rocket-like": rocket_like,
    "unstable-2x2": unstable_feedback,
    "at-rest": at_rest,
    "tiny-windows": tiny_windows,
    "infeasible-3x3": infeasible_3x3,
}


def build(name: str, **kwargs) -> ZooCase:
    """Build the case ``name`` of :data:`CASES`.

    Parameters
    ----------
    name : str
        A key of :data:`CASES`.
    **kwargs
        Passed to its builder (``seed``, ``noisy``, ``steps``, ...).

    Returns
    -------
    ZooCase

    Raises
    ------
    ValueError
        For an unknown name.
    """
    if name not in CASES:
        raise ValueError(f"name must be one of {tuple(CASES)}, got {name!r}")
    return CASES[name](**kwargs)
