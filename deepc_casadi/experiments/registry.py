"""The tuners the experiments know: one :class:`TunerEntry` per tuner.

An entry says everything ``compare`` needs about a tuner: its name (``--tuners``), its label
and colour in tables and plots, how to train it offline (optional, with a budget per size
preset) and how to build it for one closed-loop run. Adding a tuner to the command line is
writing the tuner and its entry; nothing else changes.

Three sources of entries, looked up in this order by :func:`resolve_tuner`:

* the built-in ones in :data:`BUILTIN`: the paper's four, the best fixed λ_g of a sweep on
  held-out seeds, the data-length normalization ``λ = β·Nc`` of Mattsson et al. (2024) around
  the baseline, and the crossing rule adapted from Breschi et al. (2023);
* installed packages, through the ``deepc_casadi.tuners`` entry-point group (the entry
  point's name is the tuner's name, its object a :class:`TunerEntry` or a factory);
* a ``module:attribute`` reference (``--tuner mypkg.tuning:make``), importable from the
  current folder or ``sys.path``.

A *factory* is a callable taking a :class:`TunerContext` (or no argument) and returning a
:class:`deepc_casadi.Tuner`; it becomes an entry without training, named after the attribute.

Examples
--------
>>> from deepc_casadi.experiments.registry import BUILTIN, resolve_tuner
>>> list(BUILTIN)
['fixed', 'sarsa', 'hanke', 'hunt', 'best_fixed', 'normalized', 'crossing']
>>> resolve_tuner("hanke").short
'Hanke-Raus'
"""

from __future__ import annotations

import importlib
import inspect
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .scenarios import Scenario
from .training import train_best_fixed, train_hanke, train_hunt, train_sarsa

__all__ = [
    "BUILTIN",
    "DEFAULT_TUNERS",
    "ENTRY_POINT_GROUP",
    "TrainContext",
    "TunerContext",
    "TunerEntry",
    "available_tuners",
    "resolve_tuner",
]

#: The entry-point group an installed package registers its tuners in.
ENTRY_POINT_GROUP = "deepc_casadi.tuners"

SIZE_NAMES = ("quick", "default", "full")


@dataclass(frozen=True)
class TunerContext:
    """What a tuner's ``build`` gets for one closed-loop run.

    Attributes
    ----------
    scenario : Scenario
        The evaluation setting.
    controller : DeePC
        The run's controller (reset; a tuner may read its data or settings).
    seed : int
        Seed for the tuner's own random draws (independent of the noise seed).
    info : dict
        What the entry's ``train`` returned (empty without training), e.g. ``lambda_g``
        or the ``path`` of a saved table.
    """

    scenario: Scenario
    controller: Any
    seed: int
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrainContext:
    """What a tuner's ``train`` gets.

    Attributes
    ----------
    scenario : Scenario
        The setting to train on (its plant, noise, initial state, controller).
    controller : DeePC
        The scenario's controller on the run's data set.
    plant : plants.Plant
        The scenario's plant.
    budget : int
        The training budget (samples, epochs, ...: the entry's unit), from the size preset,
        the scenario or the command line.
    seed : int
        Seed of the training draws.
    path : str
        A file name without suffix in the output folder's ``tuners/``: a trainer that saves a
        file writes it as ``path + suffix`` and returns its name under ``"path"`` (a later
        run with the same settings then loads it instead of training).
    options : dict
        Extra keywords of the tuner (e.g. S-DeePC's hyperparameters in ``sensitivity``).
    """

    scenario: Scenario
    controller: Any
    plant: Any
    budget: int
    seed: int
    path: str
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TunerEntry:
    """One tuner of the experiments.

    Attributes
    ----------
    name : str
        Key on the command line (``--tuners name``) and in the result files.
    label : str or callable
        Row label in tables and legend in plots; a callable ``label(scenario, info)`` may
        show a fitted value.
    build : callable
        ``build(ctx: TunerContext) -> Tuner``: a new tuner for one run. It must be a
        module-level function (pickled by name to send it to worker processes).
    color : str or None
        Matplotlib colour (None: the next of the cycle).
    train : callable or None
        ``train(ctx: TrainContext) -> dict``: the offline stage, returning JSON-ready
        figures (``lambda_g``, a saved ``path``, ...) that ``build`` then reads from
        ``ctx.info``. None: nothing to train.
    budgets : dict
        Training budget per size preset (``"quick"``, ``"default"``, ``"full"``); a
        scenario's ``budgets[name]`` and the command line override it.
    budget_name : str
        What the budget counts, for messages and the summary (e.g. ``"samples per λ_g"``).
    describe : callable or None
        ``describe(info) -> str``: the training line of the summary (default: the budget
        and the training time).
    title : str
        Short name in the summary's text (default: :attr:`label` if it is a string, else
        :attr:`name`).
    constant : callable or None
        ``constant(scenario, info) -> float or None``: the λ_g the built tuner proposes at
        every step, when it is a constant known without building it (None: not known).
        ``compare`` runs tuners with the same constant on the same data set and seed once.
    """

    name: str
    label: str | Callable[[Scenario, Mapping[str, Any]], str]
    build: Callable[[TunerContext], Any]
    color: str | None = None
    train: Callable[[TrainContext], dict] | None = None
    budgets: Mapping[str, int] = field(default_factory=dict)
    budget_name: str = "budget"
    describe: Callable[[Mapping[str, Any]], str] | None = None
    title: str = ""
    constant: Callable[[Scenario, Mapping[str, Any]], float | None] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip() or "," in self.name:
            raise ValueError(
                f"a tuner name must be a non-empty string without commas, got {self.name!r}"
            )
        if not callable(self.build):
            raise TypeError(f"tuner {self.name!r}: build must be callable, got {self.build!r}")
        if self.train is not None and not callable(self.train):
            raise TypeError(f"tuner {self.name!r}: train must be callable or None")

    def label_for(self, scenario: Scenario, info: Mapping[str, Any]) -> str:
        """The row label for this scenario and training.

        Parameters
        ----------
        scenario : Scenario
            The evaluation setting.
        info : dict
            What :attr:`train` returned (empty without training).

        Returns
        -------
        str
            :attr:`label`, or its value when it is callable.
        """
        return self.label(scenario, info) if callable(self.label) else str(self.label)

    def budget_for(self, scenario: Scenario, size: str) -> int:
        """The training budget of this size preset on this scenario.

        Parameters
        ----------
        scenario : Scenario
            Its ``budgets[name][size]`` wins over :attr:`budgets`.
        size : {"quick", "default", "full"}
            The size preset.

        Returns
        -------
        int
            The budget (0 for an entry without a budget for this size).
        """
        own = scenario.budgets.get(self.name, {})
        return int(own.get(size, self.budgets.get(size, 0)))

    def training_line(self, info: Mapping[str, Any]) -> str:
        """The summary's line about this tuner's training.

        Parameters
        ----------
        info : dict
            What :attr:`train` returned, with ``loaded`` (bool) and ``train_time`` (s).

        Returns
        -------
        str
            A Markdown list item.
        """
        src = "loaded from the output folder" if info.get("loaded") else "trained now"
        if self.describe is not None:
            text = self.describe(info)
        else:
            text = f"{info.get('budget')} ({self.budget_name}), {info.get('train_time', 0):.1f} s"
        return f"- {self.short}: {text} ({src})."

    @property
    def short(self) -> str:
        """:attr:`title`, else :attr:`label` when it is a string, else :attr:`name`."""
        return self.title or (self.label if isinstance(self.label, str) else self.name)


# ----------------------------------------------------------------------------- built-ins
def _build_fixed(ctx: TunerContext):
    from tuners import FixedTuner

    return FixedTuner(float(ctx.info.get("lambda_g", ctx.scenario.baseline_lambda)))


def _build_constant(ctx: TunerContext):
    from tuners import FixedTuner

    # Hanke-Raus and DeePC-Hunt are offline: online they are their fitted constant
    return FixedTuner(float(ctx.info["lambda_g"]))


def _build_sarsa(ctx: TunerContext):
    from tuners import SarsaTuner

    tuner = SarsaTuner.load(ctx.info["path"], seed=ctx.seed)
    tuner.explore = bool(ctx.info.get("explore", True))
    tuner.learn = bool(ctx.info.get("learn", True))
    return tuner


def _build_normalized(ctx: TunerContext):
    from tuners import DataNormalizedTuner, FixedTuner

    # the baseline λ_g was tuned on data of normalize_T samples: λ = β·Nc with β = λ/Nc_ref
    sc = ctx.scenario
    L = int(sc.controller["T_ini"]) + int(sc.controller["horizon"])
    nc_ref = _normalize_T(sc, ctx.info) - L + 1
    inner = FixedTuner(float(ctx.info.get("lambda_g", sc.baseline_lambda)))
    return DataNormalizedTuner(inner, nc=int(ctx.controller.Nc), nc_ref=nc_ref)


def _build_crossing(ctx: TunerContext):
    from tuners import CrossingTuner

    sc = ctx.scenario
    first, last, count = ctx.info.get("grid", CROSSING_GRID)
    grid = np.geomspace(float(first), float(last), int(count))
    every = int(ctx.info.get("every", CROSSING_EVERY))
    return CrossingTuner(ctx.controller, noise_var=float(sc.noise[1]), grid=grid, every=every)


def _constant_fixed(sc: Scenario, info: Mapping[str, Any]) -> float:
    return float(info.get("lambda_g", sc.baseline_lambda))


def _constant_fitted(sc: Scenario, info: Mapping[str, Any]) -> float | None:
    return float(info["lambda_g"]) if "lambda_g" in info else None


def _constant_normalized(sc: Scenario, info: Mapping[str, Any]) -> float | None:
    # the λ DataNormalizedTuner proposes, computed as it does: λ·Nc/Nc_ref (Hankel columns)
    T = sc.data.get("T")
    if T is None:
        return None
    L = int(sc.controller["T_ini"]) + int(sc.controller["horizon"])
    nc, nc_ref = int(T) - L + 1, _normalize_T(sc, info) - L + 1
    return float(_constant_fixed(sc, info)) * nc / nc_ref


def _normalize_T(sc: Scenario, info: Mapping[str, Any]) -> int:
    # default: the baseline λ_g was tuned on the scenario's own data length
    return int(info.get("normalize_T", sc.data.get("T", 0)))


#: ``(first, last, count)`` of the crossing rule's log grid of λ_g.
CROSSING_GRID = (1e-3, 10.0, 7)

#: The crossing rule decides every this many steps (one QP per grid value each time).
CROSSING_EVERY = 10


def _describe_sarsa(info: Mapping[str, Any]) -> str:
    return (
        f"grid mode, {info['budget']} samples per λ_g value, {info['decisions']} decisions, "
        f"{100 * info['visited_states']:.2f} % of the states visited, "
        f"{info['train_time']:.1f} s"
    )


def _describe_hanke(info: Mapping[str, Any]) -> str:
    return f"λ_g = {info['lambda_g']:.4g} in {info['train_time']:.2f} s"


def _describe_hunt(info: Mapping[str, Any]) -> str:
    failed = info.get("failed_steps", 0)
    note = (
        f"; {failed} of {info['training_steps']} training steps were not solved in the best "
        f"of {info['attempts']} attempts (fallback input, no derivative: the gradient is "
        "biased)"
        if failed
        else ""
    )
    return (
        f"λ_g = {info['lambda_g']:.4g} after {info['budget']} epochs on a perturbed model, "
        f"{info['train_time']:.1f} s{note}"
    )


def _describe_best(info: Mapping[str, Any]) -> str:
    return (
        f"λ_g = {info['lambda_g']:.4g}, the lowest median stage cost of "
        f"{len(info['grid'])} λ_g values on {len(info['train_seeds'])} held-out training "
        f"seed(s) ({info['runs']} runs, {info['train_time']:.1f} s)"
    )


def _fitted(title: str) -> Callable[[Scenario, Mapping[str, Any]], str]:
    return lambda sc, info: f"{title} (λ_g = {info['lambda_g']:.3g})"


#: The built-in tuners: the paper's four, then the literature's three.
BUILTIN: dict[str, TunerEntry] = {
    e.name: e
    for e in (
        TunerEntry(
            "fixed",
            lambda sc, info: f"fixed λ_g = {info.get('lambda_g', sc.baseline_lambda):g}",
            _build_fixed,
            color="k",
            title="fixed λ_g",
            constant=_constant_fixed,
        ),
        TunerEntry(
            "sarsa",
            "S-DeePC (SARSA)",
            _build_sarsa,
            color="tab:red",
            train=train_sarsa,
            budgets={"quick": 45, "default": 60, "full": 1000},
            budget_name="samples per λ_g value",
            describe=_describe_sarsa,
            title="S-DeePC",
        ),
        TunerEntry(
            "hanke",
            _fitted("Hanke-Raus"),
            _build_constant,
            color="tab:blue",
            train=train_hanke,
            describe=_describe_hanke,
            title="Hanke-Raus",
            constant=_constant_fitted,
        ),
        TunerEntry(
            "hunt",
            _fitted("DeePC-Hunt"),
            _build_constant,
            color="tab:green",
            train=train_hunt,
            budgets={"quick": 2, "default": 5, "full": 20},
            budget_name="epochs",
            describe=_describe_hunt,
            title="DeePC-Hunt",
            constant=_constant_fitted,
        ),
        TunerEntry(
            "best_fixed",
            _fitted("best fixed"),
            _build_constant,
            color="tab:gray",
            train=train_best_fixed,
            budgets={"quick": 1, "default": 1, "full": 2},
            budget_name="training seeds",
            describe=_describe_best,
            title="best fixed λ_g",
            constant=_constant_fitted,
        ),
        TunerEntry(
            "normalized",
            lambda sc, info: f"β·Nc (λ_g = {sc.baseline_lambda:g} at T = {_normalize_T(sc, info)})",
            _build_normalized,
            color="tab:purple",
            title="data-normalized λ_g",
            constant=_constant_normalized,
        ),
        TunerEntry(
            "crossing",
            f"crossing rule (every {CROSSING_EVERY} steps)",
            _build_crossing,
            color="tab:orange",
            title="crossing rule",
        ),
    )
}

#: The tuners ``compare`` runs by default: the paper's four and the literature's three.
DEFAULT_TUNERS = tuple(BUILTIN)


# ----------------------------------------------------------------------------- plug-ins
class ImportedFactory:
    """A ``module:attribute`` factory, imported where it is called (picklable by its text).

    Parameters
    ----------
    ref : str
        ``"package.module:attribute"`` (the attribute may be dotted).

    Examples
    --------
    >>> f = ImportedFactory("tuners:FixedTuner")
    >>> type(f.load()).__name__
    'type'
    """

    def __init__(self, ref: str) -> None:
        self.ref = ref

    def load(self) -> Any:
        """The referenced object.

        Returns
        -------
        object
            ``getattr(import_module(module), attribute)``.

        Raises
        ------
        ValueError
            If the text is not ``module:attribute``, the module cannot be imported or has no
            such attribute.
        """
        return _import_ref(self.ref)

    def __call__(self, ctx: TunerContext) -> Any:
        """Call the factory with ``ctx`` (or with no argument if it takes none).

        Parameters
        ----------
        ctx : TunerContext
            The run's context.

        Returns
        -------
        Tuner
            What the factory returns.
        """
        return _call_factory(self.load(), ctx, self.ref)

    def __repr__(self) -> str:
        return f"ImportedFactory({self.ref!r})"


def _import_ref(ref: str, what: str = "--tuner") -> Any:
    module, sep, attr = ref.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"{what} {ref!r}: expected module:function (e.g. mypkg.tuning:make)")
    if "" not in sys.path and str(Path.cwd()) not in sys.path:
        # as `python -m`: a module in the current folder is importable
        sys.path.insert(0, str(Path.cwd()))
    try:
        obj = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"{what} {ref!r}: cannot import {module!r} ({exc})") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"{what} {ref!r}: {module!r} has no attribute {attr!r}") from None
    return obj


def _call_factory(fn: Callable, ctx: TunerContext, where: str) -> Any:
    try:
        params = inspect.signature(fn).parameters.values()
        takes_ctx = any(
            p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL)
            and (p.default is p.empty or p.kind == p.VAR_POSITIONAL)
            for p in params
        )
    except (TypeError, ValueError):
        takes_ctx = True
    tuner = fn(ctx) if takes_ctx else fn()
    for method in ("reset", "propose", "observe"):
        if not callable(getattr(tuner, method, None)):
            raise TypeError(
                f"tuner factory {where}: returned {type(tuner).__name__}, which has no "
                f"{method}() method (a Tuner needs reset, propose and observe)"
            )
    return tuner


def _as_entry(obj: Any, name: str, ref: str) -> TunerEntry:
    if isinstance(obj, TunerEntry):
        return obj
    if callable(obj):
        return TunerEntry(name, name, ImportedFactory(ref))
    raise TypeError(
        f"tuner {ref!r} is a {type(obj).__name__}: expected a TunerEntry or a factory (a "
        "callable returning a Tuner)"
    )


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def available_tuners() -> list[str]:
    """Names usable in ``--tuners``: the built-in ones, then the installed ones.

    Returns
    -------
    list of str
        :data:`BUILTIN`'s keys followed by the names in the ``deepc_casadi.tuners``
        entry-point group (sorted).
    """
    return list(BUILTIN) + sorted(n for n in _entry_points() if n not in BUILTIN)


def resolve_tuner(spec: str | TunerEntry) -> TunerEntry:
    """The entry of a tuner name, an installed tuner or a ``module:factory`` reference.

    Parameters
    ----------
    spec : str or TunerEntry
        A built-in name, an entry-point name, ``"module:attribute"`` (a TunerEntry or a
        factory), or an entry (returned as is).

    Returns
    -------
    TunerEntry
        The entry; a factory becomes an entry named after its attribute, without training.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the available ones) or a reference that
        cannot be imported.
    TypeError
        For a referenced object that is neither an entry nor callable.
    """
    if isinstance(spec, TunerEntry):
        return spec
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"a tuner is a name or module:factory, got {spec!r}")
    spec = spec.strip()
    if spec in BUILTIN:
        return BUILTIN[spec]
    eps = _entry_points()
    if spec in eps:
        ep = eps[spec]
        try:
            obj = ep.load()
        except Exception as exc:  # a broken third-party package: say which one
            raise ValueError(
                f"tuner {spec!r} (entry point {ep.value} in group {ENTRY_POINT_GROUP}) "
                f"cannot be loaded: {exc}"
            ) from exc
        entry = _as_entry(obj, spec, ep.value)
        return entry
    if ":" in spec:
        obj = _import_ref(spec)
        return _as_entry(obj, spec.rpartition(":")[2].rpartition(".")[2], spec)
    raise ValueError(
        f"unknown tuner {spec!r}; expected one of {', '.join(available_tuners())} or module:factory"
    )
