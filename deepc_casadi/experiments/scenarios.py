"""The paper's evaluation scenarios as data (S-DeePC paper §4; DESIGN.md §8).

A :class:`Scenario` fixes everything a run depends on except the tuner and the seed: the plant,
the data set, the controller settings, the noise schedule, the initial state and the scoring.
Builders turn it into objects; everything is rebuilt from these numbers in every worker, so
serial, multi-process and Dask runs see the same problem.

>>> from deepc_casadi.experiments import SCENARIOS
>>> sorted(SCENARIOS)
['gaussian', 'plant_change', 'spring', 'spring_change', 'uniform']
>>> SCENARIOS["gaussian"].change_step
600
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from ..presets import FIEDLER_SPRING, PAPER_LTI

__all__ = ["Scenario", "SCENARIOS", "DATA_METHODS", "get_scenario"]

#: How the controller uses its data: ``"raw"`` (the measured data as they are) or
#: ``"low-rank"`` (the paper's step: the Cadzow approximation of rank ``m·L + n``,
#: :data:`~deepc_casadi.presets.PAPER_LOW_RANK`).
DATA_METHODS = ("raw", "low-rank")


@dataclass(frozen=True)
class Scenario:
    """One closed-loop evaluation setting.

    Attributes
    ----------
    name : str
        Key in :data:`SCENARIOS`.
    title : str
        One line for tables and plots.
    plant : str
        Plant constructor: a function of :mod:`plants` (``"paper_lti"``,
        ``"triple_mass_spring"``), ``"module:function"`` (called without arguments), or
        ``"matrices"`` (:func:`plants.from_matrices` of :attr:`plant_matrices`).
    data : dict
        Keywords of :func:`plants.collect_data` (``T``, ``variance``, ``excitation``).
    data_noise : tuple
        Output noise during data collection: ``("gaussian", variance)`` or
        ``("uniform", variance)`` (zero mean).
    controller : dict
        :class:`deepc_casadi.DeePC` keywords (a preset).
    noise : tuple
        Evaluation noise: ``(kind, variance, t_change)``, the variance doubled at ``t_change``
        seconds (``t_change = None``: no change).
    steps : int
        Closed-loop samples per run.
    x0 : tuple or None
        Initial state (``None``: the plant's own ``x0``).
    control_start : int
        First controlled step.
    actions : tuple
        ``(first, step, count)`` of the S-DeePC λ_g grid.
    settle : tuple
        ``("J", tol)``: settling step = first step after which the window objective stays at
        or below ``tol`` until the noise change; ``("Jrel", f)``: first step after which J stays
        within a factor ``f`` (above or below) of the run's steady level, the median J over
        the second half of the segment before the change (the paper's absolute J values
        depend on scalings it does not state);
        ``("y", tol)``: first step after which every noise-free output stays within ``tol``
        of the reference.
    hanke_ref : tuple
        Output reference used by the Hanke-Raus fit (the rule needs a nonzero right side).
    hunt_x0_std : float
        Spread of the random initial states of DeePC-Hunt's training episodes (around
        ``x0``).
    hunt_steps : int
        Samples per DeePC-Hunt training episode.
    window : int
        Samples per window of the paper's objective ``J = |‖u‖₂ − M|``.
    budgets : dict
        Training budgets by tuner name and size preset (``{"sarsa": {"quick": 15}}``),
        where they differ from the tuner's own (the spring runs last 150 samples, not
        2200, so S-DeePC needs fewer per λ_g value).
    plant_matrices : dict
        With ``plant="matrices"``: the keywords of :func:`plants.from_matrices` (``A``,
        ``B``, ``C``, optional ``D``, ``dt``, ``x0``, ``u_min``, ``u_max``) as lists.
    sample_time : float or None
        Sample time of the plant (s); None: the built-in plants' (0.1 s for the spring,
        0.01 s otherwise).
    noise_factor : float
        Factor of the noise variance at the change time (the paper doubles it).
    reference : float or tuple
        Output reference of the evaluation runs (a scalar for every output, or one value
        per output).
    plant_options : dict
        Keywords of the plant constructor (e.g. :func:`plants.paper_lti_change`'s ``A``,
        ``B_gain`` and ``change_step``). A plant with a ``nominal`` attribute (a
        :class:`plants.ChangingPlant`) has its data collected on the nominal plant, and its
        ``change_step`` is the scenario's change when the noise does not change.
    data_method : {"raw", "low-rank"}
        ``"low-rank"``: the controller uses the paper's low-rank approximation of the data
        (``hankel_rank="auto"`` with the plant's order), see :data:`DATA_METHODS`.
    blowup : float
        A run has blown up when ``max |y_true − r|`` over its last window exceeds this (or
        is not finite).
    best_fixed_grid : tuple
        ``(first, last, count)`` of the log grid the best-fixed-λ row is chosen from.
    """

    name: str
    title: str
    plant: str
    data: dict
    data_noise: tuple
    controller: dict
    noise: tuple
    steps: int
    x0: tuple | None = None
    control_start: int = 0
    actions: tuple = (0.006, 0.006, 101)
    settle: tuple = ("Jrel", 2.0)
    hanke_ref: tuple = (1.0, 0.5)
    hunt_x0_std: float = 0.01
    hunt_steps: int = 40
    window: int = 40
    budgets: dict = field(default_factory=dict)
    plant_matrices: dict = field(default_factory=dict)
    sample_time: float | None = None
    noise_factor: float = 2.0
    reference: float | tuple = 0.0
    plant_options: dict = field(default_factory=dict)
    data_method: str = "raw"
    blowup: float = 1.0
    best_fixed_grid: tuple = (1e-3, 10.0, 9)

    def __post_init__(self) -> None:
        if self.data_method not in DATA_METHODS:
            raise ValueError(
                f"data_method must be one of {', '.join(DATA_METHODS)}, got {self.data_method!r}"
            )

    @property
    def is_spring(self) -> bool:
        """True for the triple-mass-spring plants (changing or not)."""
        return self.plant.startswith("triple_mass_spring")

    @property
    def dt(self) -> float:
        """Sample time of the plant (s)."""
        if self.sample_time is not None:
            return float(self.sample_time)
        return 0.1 if self.is_spring else 0.01

    @property
    def noise_change_step(self) -> int | None:
        """Index of the first sample with the changed noise (``None`` without a change)."""
        t_change = self.noise[2]
        return None if t_change is None else int(round(t_change / self.dt))

    @property
    def plant_change_step(self) -> int | None:
        """First step of the plant's parameter change (``None``: the plant does not change)."""
        k = self.plant_options.get("change_step")
        return None if k is None else int(k)

    @property
    def change_step(self) -> int | None:
        """The change the metrics split at: the noise change, else the plant change."""
        k = self.noise_change_step
        return self.plant_change_step if k is None else k

    @property
    def change_kind(self) -> str:
        """``"noise"``, ``"plant"`` or ``"none"``: what changes at :attr:`change_step`."""
        if self.noise_change_step is not None:
            return "noise"
        return "plant" if self.plant_change_step is not None else "none"

    def with_data_method(self, method: str) -> Scenario:
        """The same scenario with the controller on ``"raw"`` or ``"low-rank"`` data.

        Parameters
        ----------
        method : {"raw", "low-rank"}
            See :data:`DATA_METHODS`.

        Returns
        -------
        Scenario
            A copy with :attr:`data_method` replaced (its :meth:`key` differs).

        Raises
        ------
        ValueError
            For an unknown method.
        """
        return replace(self, data_method=method)

    @property
    def action_grid(self) -> np.ndarray:
        """The S-DeePC λ_g grid."""
        first, step, count = self.actions
        return first + step * np.arange(count)

    @property
    def baseline_lambda(self) -> float:
        """The λ_g of the fixed baseline (the preset's)."""
        return float(self.controller["lambda_g"])

    def key(self) -> str:
        """A short hash of every setting (names trained tuners and cache entries).

        Returns
        -------
        str
            The first 12 hex digits of the SHA-256 of the scenario's fields as sorted JSON:
            equal for equal settings, in every process and on every run.

        Examples
        --------
        >>> sc = SCENARIOS["gaussian"]
        >>> len(sc.key()), sc.key() == sc.with_steps(100).key()
        (12, False)
        """
        blob = json.dumps(asdict(self), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:12]

    def with_steps(self, steps: int) -> Scenario:
        """The same scenario with another run length (the noise change stays in place).

        Parameters
        ----------
        steps : int
            Closed-loop samples per run (converted with ``int``; not checked here, the
            caller keeps it long enough for a window after control starts).

        Returns
        -------
        Scenario
            A copy with ``steps`` replaced; the noise change keeps its time in seconds, so a
            run shorter than it has no change in it.
        """
        return replace(self, steps=int(steps))

    def make_plant(self):
        """The plant (a :class:`plants.Plant`).

        Returns
        -------
        plants.Plant
            A new instance of the constructor named by :attr:`plant`.
        """
        import plants

        if self.plant == "matrices":
            return plants.from_matrices(**self.plant_matrices, name=self.name)
        if ":" in self.plant:
            from .registry import _import_ref

            return _import_ref(self.plant, what="plant")(**self.plant_options)
        return getattr(plants, self.plant)(**self.plant_options)

    def make_nominal_plant(self):
        """The plant before any parameter change (the one the data are collected on).

        Returns
        -------
        plants.Plant
            ``make_plant().nominal`` for a :class:`plants.ChangingPlant`, else
            :meth:`make_plant`.
        """
        plant = self.make_plant()
        return getattr(plant, "nominal", None) or plant

    def nominal_state(self) -> np.ndarray:
        """:meth:`initial_state` without a changing plant's clock (the nominal plant's state).

        Returns
        -------
        ndarray, shape (nominal nx,)
            The physical initial state.
        """
        return self.initial_state()[: self.make_nominal_plant().nx]

    def make_data(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """The data set ``(u_data, y_data)`` drawn with ``seed``.

        Parameters
        ----------
        seed : int
            Seed of :func:`plants.collect_data` (excitation and noise; the same seed gives the
            same data).

        Returns
        -------
        u_data : ndarray, shape (T, m)
            The excitation applied, ``T = data["T"]``.
        y_data : ndarray, shape (T, p)
            The outputs measured with the :attr:`data_noise`.
        """
        from plants import collect_data

        plant = self.make_nominal_plant()
        kind, variance = self.data_noise
        return collect_data(plant, noise=_noise(kind, variance), seed=seed, **self.data)

    def make_noise(self, change: bool = True):
        """The evaluation noise model.

        Parameters
        ----------
        change : bool, optional
            False: the first variance throughout, without the change (training under fixed
            conditions); default True.

        Returns
        -------
        plants.NoiseModel
            A zero-mean :class:`plants.GaussianNoise` or :class:`plants.UniformNoise` with the
            variance of :attr:`noise`, or, with a change time, a :class:`plants.ScheduledNoise`
            that switches to :attr:`noise_factor` times that variance at ``t_change``
            seconds.

        Raises
        ------
        ValueError
            If the noise kind is neither ``"gaussian"`` nor ``"uniform"``.
        """
        from plants import ScheduledNoise

        kind, variance, t_change = self.noise
        first = _noise(kind, variance)
        if t_change is None or not change:
            return first
        changed = _noise(kind, self.noise_factor * variance)
        return ScheduledNoise([(0.0, first), (float(t_change), changed)])

    def initial_state(self) -> np.ndarray:
        """The initial state of every evaluation run.

        Returns
        -------
        ndarray, shape (nx,)
            :attr:`x0` as floats, or the plant's own ``x0`` when it is ``None``.
        """
        if self.x0 is None:
            return np.asarray(self.make_plant().x0, float)
        return np.asarray(self.x0, float)

    def make_controller(self, data_seed: int, solver: str = "daqp", **overrides: Any):
        """A :class:`deepc_casadi.DeePC` on the data set ``data_seed``.

        Parameters
        ----------
        data_seed : int
            Seed of the data set (:meth:`make_data`).
        solver : str, optional
            QP solver (default ``"daqp"``). Unless ``overrides`` names one, the fallback
            solver is the controller's ``"auto"``: ``"proxqp"`` for DAQP, ``"daqp"`` for any
            other.
        **overrides : Any
            :class:`~deepc_casadi.DeePC` keywords that replace the scenario's preset ones.

        Returns
        -------
        DeePC
            A new controller (building it may generate and compile C, or load it from the
            disk cache).
        """
        from ..controller import DeePC

        u_d, y_d = self.make_data(data_seed)
        kw = dict(self.controller)
        if self.data_method == "low-rank":
            kw.update(hankel_rank="auto", order=int(self.make_nominal_plant().nx))
        kw.update(overrides)
        return DeePC(u_d, y_d, solver=solver, **kw)


def _noise(kind: str, variance: float):
    from plants import GaussianNoise, UniformNoise

    if kind == "gaussian":
        return GaussianNoise(variance)
    if kind == "uniform":
        return UniformNoise(mean=0.0, variance=variance)
    raise ValueError(f"noise kind must be 'gaussian' or 'uniform', got {kind!r}")


#: The three scenarios of the paper (§4.2 Gaussian, §4.2 uniform, §4.3 spring).
SCENARIOS: dict[str, Scenario] = {
    "gaussian": Scenario(
        name="gaussian",
        title="paper_lti, N(0, 1e-6) output noise, variance doubled at t = 6 s",
        plant="paper_lti",
        data=dict(T=600, variance=1e-3),
        data_noise=("gaussian", 1e-6),
        controller=dict(PAPER_LTI),
        noise=("gaussian", 1e-6, 6.0),
        steps=2200,
        x0=(0.0, 0.0),
    ),
    "uniform": Scenario(
        name="uniform",
        title="paper_lti, U(0, 1e-5) output noise (mean, variance), doubled at t = 15 s",
        plant="paper_lti",
        data=dict(T=600, variance=1e-3),
        data_noise=("uniform", 1e-5),
        controller=dict(PAPER_LTI),
        noise=("uniform", 1e-5, 15.0),
        steps=2200,
        x0=(0.0, 0.0),
    ),
    "spring": Scenario(
        name="spring",
        title="triple-mass-spring from 10 rad, N(0, 2.5e-9) noise, control from t = 0.4 s",
        plant="triple_mass_spring",
        # data from rest (the discs start at 10 rad only in the evaluation runs)
        data=dict(T=400, excitation="uniform", variance=0.7**2 / 3, x0=(0.0,) * 8),
        data_noise=("gaussian", 2.5e-9),
        controller=dict(FIEDLER_SPRING),
        noise=("gaussian", 2.5e-9, None),
        steps=150,
        x0=None,
        # the paper starts control at t = 0.3 s; T_ini = 4 past samples are needed first
        control_start=4,
        actions=(0.01, 0.01, 100),
        settle=("y", 0.05),
        hanke_ref=(1.0, 0.5, 0.25),
        hunt_x0_std=0.5,
        hunt_steps=60,
        window=10,
        budgets={"sarsa": {"quick": 15, "default": 30, "full": 150}},
    ),
    "plant_change": Scenario(
        name="plant_change",
        title=(
            "paper_lti_change: A₂₂ stepped 1.5 → 1.51 (|eig| 0.9995 → 1.0019) and B halved at "
            "t = 6 s, N(0, 1e-6) output noise (no noise change)"
        ),
        plant="paper_lti_change",
        plant_options=dict(
            A=((0.49, 4.0), (-0.066, 1.51)), B_gain=0.5, change_step=600, ramp_steps=0
        ),
        data=dict(T=600, variance=1e-3),
        data_noise=("gaussian", 1e-6),
        controller=dict(PAPER_LTI),
        noise=("gaussian", 1e-6, None),
        steps=2200,
        x0=(0.0, 0.0, 0.0),
    ),
    "spring_change": Scenario(
        name="spring_change",
        title=(
            "triple_mass_spring_change from 10 rad: every spring constant halved at t = 5 s, "
            "N(0, 2.5e-9) noise, control from t = 0.4 s"
        ),
        plant="triple_mass_spring_change",
        plant_options=dict(spring_scale=(0.5, 0.5, 0.5, 0.5), change_step=50),
        data=dict(T=400, excitation="uniform", variance=0.7**2 / 3, x0=(0.0,) * 8),
        data_noise=("gaussian", 2.5e-9),
        controller=dict(FIEDLER_SPRING),
        noise=("gaussian", 2.5e-9, None),
        steps=150,
        x0=None,
        control_start=4,
        actions=(0.01, 0.01, 100),
        settle=("y", 0.05),
        hanke_ref=(1.0, 0.5, 0.25),
        hunt_x0_std=0.5,
        hunt_steps=60,
        window=10,
        budgets={"sarsa": {"quick": 15, "default": 30, "full": 150}},
    ),
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (clear error for an unknown one).

    Parameters
    ----------
    name : str
        A key of :data:`SCENARIOS`.

    Returns
    -------
    Scenario
        The stored scenario (frozen, shared: derive variants with
        :func:`dataclasses.replace` or :meth:`Scenario.with_steps`).

    Raises
    ------
    ValueError
        If ``name`` is not a key of :data:`SCENARIOS`.

    Examples
    --------
    >>> get_scenario("spring").plant
    'triple_mass_spring'
    """
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; expected one of {', '.join(sorted(SCENARIOS))}"
        ) from None
