"""Additive output-noise models, all driven by a caller-supplied ``numpy.random.Generator``.

Every model has ``sample(n_steps, ny, dt, rng, t0=0) -> ndarray (n_steps, ny)``, where row k
is the noise added to ``y`` at sample ``t0 + k``, i.e. at time ``(t0 + k) * dt`` seconds.

For the built-in models, drawing ``n`` samples at once consumes the generator exactly like
``n`` one-sample calls with increasing ``t0``, so a closed loop that samples step by step sees
the same noise as an open-loop batch with the same seed.
"""

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .plant import _check_dim

__all__ = [
    "NoiseModel",
    "NoNoise",
    "GaussianNoise",
    "UniformNoise",
    "ScheduledNoise",
    "gaussian_doubling",
    "uniform_doubling",
]


def _check_sample_args(n_steps: object, ny: object, dt: object, rng: object, t0: object):
    for label, value, minimum in (("n_steps", n_steps, 0), ("ny", ny, 1), ("t0", t0, 0)):
        _check_dim(value, label, minimum)
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
        raise TypeError(f"dt must be a positive real number, got {type(dt).__name__}.")
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}.")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed)), "
            f"got {type(rng).__name__}."
        )
    return int(n_steps), int(ny), float(dt), int(t0)


def _as_param(value: ArrayLike, what: str, nonnegative: bool) -> float | np.ndarray:
    """Scalar or per-channel 1-D parameter; finite (and >= 0 for variances)."""
    try:
        raw = np.asarray(value)
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{what} must be a real number or a 1-D array, got {value!r}.") from err
    if raw.dtype == bool or (
        isinstance(value, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in value)
    ):
        # True is not a variance of 1: always a mistake, refused as elsewhere
        raise TypeError(f"{what} must be a real number or a 1-D array, got {value!r}.")
    if arr.ndim > 1:
        raise ValueError(f"{what} must be a scalar or a 1-D per-channel array, got {arr.shape}.")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} must be finite, got {value!r}.")
    if nonnegative and (arr < 0).any():
        raise ValueError(f"{what} must be >= 0 (it is a variance), got {value!r}.")
    return float(arr) if arr.ndim == 0 else arr.copy()


def _per_channel(value: float | np.ndarray, ny: int, what: str) -> float | np.ndarray:
    if isinstance(value, np.ndarray) and value.shape != (ny,):
        raise ValueError(f"{what} has {value.shape[0]} channels but ny = {ny} outputs.")
    return value


class NoiseModel(ABC):
    """Interface of the output-noise models."""

    @abstractmethod
    def sample(
        self, n_steps: int, ny: int, dt: float, rng: np.random.Generator, t0: int = 0
    ) -> np.ndarray:
        """Draw noise for samples ``t0 .. t0 + n_steps - 1``.

        Parameters
        ----------
        n_steps : int
            Number of samples (rows).
        ny : int
            Number of output channels (columns).
        dt : float
            Sampling time in seconds; sample k belongs to time ``(t0 + k) * dt``.
        rng : numpy.random.Generator
            Source of randomness (the caller owns the seed).
        t0 : int, optional
            Index of the first sample (default 0).

        Returns
        -------
        ndarray, shape (n_steps, ny)
        """


@dataclass(frozen=True)
class NoNoise(NoiseModel):
    """No noise: zeros, and the generator is left untouched.

    Examples
    --------
    >>> NoNoise().sample(2, 3, 0.1, np.random.default_rng(0))
    array([[0., 0., 0.],
           [0., 0., 0.]])
    """

    def sample(
        self, n_steps: int, ny: int, dt: float, rng: np.random.Generator, t0: int = 0
    ) -> np.ndarray:
        """Zeros; ``rng`` is not advanced.

        Parameters
        ----------
        n_steps : int
            Number of samples (rows).
        ny : int
            Number of output channels (columns).
        dt : float
            Sampling time in seconds.
        rng : numpy.random.Generator
            Source of randomness.
        t0 : int, optional
            Index of the first sample (default 0).

        Returns
        -------
        ndarray, shape (n_steps, ny)
        """
        n_steps, ny, _, _ = _check_sample_args(n_steps, ny, dt, rng, t0)
        return np.zeros((n_steps, ny))


@dataclass(frozen=True)
class GaussianNoise(NoiseModel):
    """White Gaussian noise ``N(mean, variance)``, independent across channels and time.

    Parameters
    ----------
    variance : float or array_like, shape (ny,)
        Variance (not standard deviation), >= 0; per channel if an array.
    mean : float or array_like, shape (ny,), optional
        Mean (default 0).

    Examples
    --------
    >>> e = GaussianNoise(1e-6).sample(100_000, 1, 0.01, np.random.default_rng(0))
    >>> bool(abs(e.var() / 1e-6 - 1) < 0.02)
    True
    """

    variance: float | np.ndarray
    mean: float | np.ndarray = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "variance", _as_param(self.variance, "variance", True))
        object.__setattr__(self, "mean", _as_param(self.mean, "mean", False))

    def sample(
        self, n_steps: int, ny: int, dt: float, rng: np.random.Generator, t0: int = 0
    ) -> np.ndarray:
        """Gaussian samples ``mean + sqrt(variance)·N(0, 1)``, per channel.

        Parameters
        ----------
        n_steps : int
            Number of samples (rows).
        ny : int
            Number of output channels (columns).
        dt : float
            Sampling time in seconds.
        rng : numpy.random.Generator
            Source of randomness.
        t0 : int, optional
            Index of the first sample (default 0).

        Returns
        -------
        ndarray, shape (n_steps, ny)
        """
        n_steps, ny, _, _ = _check_sample_args(n_steps, ny, dt, rng, t0)
        std = np.sqrt(_per_channel(self.variance, ny, "variance"))
        mean = _per_channel(self.mean, ny, "mean")
        return mean + std * rng.standard_normal((n_steps, ny))


@dataclass(frozen=True)
class UniformNoise(NoiseModel):
    """White uniform noise given, as the S-DeePC paper writes ``U(mu, theta)``, by its mean
    ``mu`` and variance ``theta``.

    A uniform law on ``[a, b]`` has mean ``(a + b) / 2`` and variance ``(b - a)**2 / 12``, so
    the support is ``mu +- sqrt(3 theta)``. Under this reading the paper's ``U(0, 1e-5)`` is
    zero-mean with support ``+-5.48e-3``. (Read as "support ``[0, 1e-5]``" it would instead be
    ``UniformNoise(mean=5e-6, variance=1e-10 / 12)``.)

    Parameters
    ----------
    mean : float or array_like, shape (ny,)
        Mean ``mu``.
    variance : float or array_like, shape (ny,)
        Variance ``theta`` >= 0.

    Examples
    --------
    >>> n = UniformNoise(0.0, 1e-5)
    >>> round(float(n.high), 6)
    0.005477
    """

    mean: float | np.ndarray
    variance: float | np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", _as_param(self.mean, "mean", False))
        object.__setattr__(self, "variance", _as_param(self.variance, "variance", True))

    @property
    def half_width(self) -> float | np.ndarray:
        """``sqrt(3 * variance)``: half the length of the support."""
        return np.sqrt(3.0 * self.variance)

    @property
    def low(self) -> float | np.ndarray:
        """Lower end of the support, ``mean - sqrt(3 variance)``."""
        return self.mean - self.half_width

    @property
    def high(self) -> float | np.ndarray:
        """Upper end of the support, ``mean + sqrt(3 variance)``."""
        return self.mean + self.half_width

    def sample(
        self, n_steps: int, ny: int, dt: float, rng: np.random.Generator, t0: int = 0
    ) -> np.ndarray:
        """Uniform samples on ``mean ± sqrt(3 variance)``, per channel.

        Parameters
        ----------
        n_steps : int
            Number of samples (rows).
        ny : int
            Number of output channels (columns).
        dt : float
            Sampling time in seconds.
        rng : numpy.random.Generator
            Source of randomness.
        t0 : int, optional
            Index of the first sample (default 0).

        Returns
        -------
        ndarray, shape (n_steps, ny)
        """
        n_steps, ny, _, _ = _check_sample_args(n_steps, ny, dt, rng, t0)
        half = _per_channel(self.half_width, ny, "variance")
        mean = _per_channel(self.mean, ny, "mean")
        return mean + half * rng.uniform(-1.0, 1.0, (n_steps, ny))


@dataclass(frozen=True)
class ScheduledNoise(NoiseModel):
    """Piecewise-in-time noise: ``[(t_start_seconds, model), ...]`` with increasing starts.

    The model of segment i produces the samples whose time ``(t0 + k) * dt`` lies in
    ``[t_start_i, t_start_{i+1})`` (up to a 1e-9-sample tolerance, so that 6.0 s at
    dt = 0.01 is sample 600 despite rounding). Before the first start there is no noise.

    Parameters
    ----------
    schedule : sequence of (float, NoiseModel)
        Start times in seconds (finite, strictly increasing) and the model in force from then.

    Examples
    --------
    >>> noise = ScheduledNoise([(0.0, GaussianNoise(1e-6)), (6.0, GaussianNoise(2e-6))])
    >>> e = noise.sample(1200, 2, 0.01, np.random.default_rng(0))
    >>> e.shape
    (1200, 2)
    """

    schedule: Sequence[tuple[float, NoiseModel]]
    _starts: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.schedule, (str, bytes)) or not isinstance(self.schedule, Sequence):
            raise TypeError(
                "schedule must be a list of (t_start_seconds, noise_model) pairs, "
                f"got {type(self.schedule).__name__}."
            )
        if len(self.schedule) == 0:
            raise ValueError("schedule must contain at least one (t_start, model) pair.")
        entries = []
        for i, entry in enumerate(self.schedule):
            if not isinstance(entry, (tuple, list)) or len(entry) != 2:
                raise TypeError(f"schedule[{i}] must be a (t_start_seconds, model) pair.")
            t_start, model = entry
            if isinstance(t_start, bool) or not isinstance(
                t_start, (int, float, np.integer, np.floating)
            ):
                raise TypeError(f"schedule[{i}] start time must be a number, got {t_start!r}.")
            if not np.isfinite(t_start):
                raise ValueError(f"schedule[{i}] start time must be finite, got {t_start!r}.")
            if not callable(getattr(model, "sample", None)):
                raise TypeError(
                    f"schedule[{i}] model must be a noise model with a sample() method, "
                    f"got {type(model).__name__}."
                )
            entries.append((float(t_start), model))
        starts = [t for t, _ in entries]
        if any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
            raise ValueError(f"schedule start times must be strictly increasing, got {starts}.")
        object.__setattr__(self, "schedule", tuple(entries))
        object.__setattr__(self, "_starts", tuple(starts))

    def switch_index(self, t_start: float, dt: float) -> int:
        """Index of the first sample at or after ``t_start`` seconds.

        Parameters
        ----------
        t_start : float
            Time in seconds.
        dt : float
            Sampling time in seconds.

        Returns
        -------
        int
            ``ceil(t_start / dt)``, with a 1e-9-sample tolerance against rounding.

        Examples
        --------
        >>> gaussian_doubling().switch_index(6.0, 0.01)
        600
        """
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
            raise TypeError(f"dt must be a positive real number, got {dt!r}.")
        if not np.isfinite(dt) or dt <= 0 or not np.isfinite(t_start):
            raise ValueError(f"need finite t_start and dt > 0, got t_start={t_start}, dt={dt}.")
        return int(np.ceil(t_start / dt - 1e-9))

    def sample(
        self, n_steps: int, ny: int, dt: float, rng: np.random.Generator, t0: int = 0
    ) -> np.ndarray:
        """Samples of the model in force at each sample's time ``(t0 + k)·dt`` (0 before the
        first start).

        Parameters
        ----------
        n_steps : int
            Number of samples (rows).
        ny : int
            Number of output channels (columns).
        dt : float
            Sampling time in seconds.
        rng : numpy.random.Generator
            Source of randomness.
        t0 : int, optional
            Index of the first sample (default 0).

        Returns
        -------
        ndarray, shape (n_steps, ny)
        """
        n_steps, ny, dt, t0 = _check_sample_args(n_steps, ny, dt, rng, t0)
        out = np.zeros((n_steps, ny))
        bounds = [self.switch_index(t, dt) for t in self._starts] + [None]
        for (_, model), k_begin, k_end in zip(self.schedule, bounds[:-1], bounds[1:], strict=True):
            a = max(k_begin, t0)
            b = t0 + n_steps if k_end is None else min(k_end, t0 + n_steps)
            if b > a:
                out[a - t0 : b - t0] = model.sample(b - a, ny, dt, rng, t0=a)
        return out


def _check_change(t_change: object) -> float:
    if isinstance(t_change, bool) or not isinstance(
        t_change, (int, float, np.integer, np.floating)
    ):
        raise TypeError(f"t_change must be a number of seconds, got {t_change!r}.")
    if not np.isfinite(t_change) or t_change <= 0:
        raise ValueError(f"t_change must be a positive finite time in seconds, got {t_change!r}.")
    return float(t_change)


def gaussian_doubling(variance: float = 1e-6, t_change: float = 6.0) -> ScheduledNoise:
    """The paper's Gaussian scenario: ``N(0, variance)``, variance doubled at ``t_change`` s.

    Parameters
    ----------
    variance : float, optional
        Variance before the change (default 1e-6, the paper's).
    t_change : float, optional
        Time of the change in seconds (default 6.0).

    Returns
    -------
    ScheduledNoise

    Examples
    --------
    >>> gaussian_doubling().schedule[1][1]
    GaussianNoise(variance=2e-06, mean=0.0)
    """
    first = GaussianNoise(variance)
    return ScheduledNoise(
        [(0.0, first), (_check_change(t_change), GaussianNoise(2.0 * first.variance))]
    )


def uniform_doubling(
    variance: float = 1e-5, t_change: float = 15.0, mean: float = 0.0
) -> ScheduledNoise:
    """The paper's uniform scenario: ``U(mean, variance)`` -> ``U(mean, 2 variance)`` at
    ``t_change`` s (mean/variance reading, see `UniformNoise`).

    Parameters
    ----------
    variance : float, optional
        Variance before the change (default 1e-5, the paper's).
    t_change : float, optional
        Time of the change in seconds (default 15.0).
    mean : float, optional
        Mean of both segments (default 0).

    Returns
    -------
    ScheduledNoise

    Examples
    --------
    >>> uniform_doubling().schedule[1]
    (15.0, UniformNoise(mean=0.0, variance=2e-05))
    """
    first = UniformNoise(mean, variance)
    return ScheduledNoise(
        [(0.0, first), (_check_change(t_change), UniformNoise(first.mean, 2.0 * first.variance))]
    )
