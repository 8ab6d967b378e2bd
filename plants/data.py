"""Open-loop data collection (the offline data set DeePC is built from)."""

import numpy as np
from numpy.typing import ArrayLike

from .noise import NoNoise
from .plant import Plant, _check_dim

__all__ = ["collect_data"]

_EXCITATIONS = ("gaussian", "uniform", "prbs")


def _excitation(kind: str, T: int, nu: int, variance: float, rng: np.random.Generator):
    # All three have zero mean and the requested variance per channel.
    if kind == "gaussian":
        return np.sqrt(variance) * rng.standard_normal((T, nu))
    if kind == "uniform":
        half = np.sqrt(3.0 * variance)
        return rng.uniform(-half, half, (T, nu))
    return np.sqrt(variance) * rng.choice([-1.0, 1.0], size=(T, nu))


def collect_data(
    plant: Plant,
    u: ArrayLike | None = None,
    *,
    T: int | None = None,
    excitation: str = "gaussian",
    variance: float = 1e-3,
    noise=None,
    x0: ArrayLike | None = None,
    seed: int | np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run `plant` open loop and return the input/output data ``(u_data, y_data)``.

    Parameters
    ----------
    plant : Plant
        The plant to excite.
    u : array_like, shape (T, nu), optional
        Input sequence to apply. When omitted, an excitation of length `T` is generated.
        A given `u` must lie inside the plant's actuator limits.
    T : int, optional
        Data length; required when `u` is omitted, must match ``len(u)`` otherwise.
    excitation : {"gaussian", "uniform", "prbs"}, optional
        Generated input, zero-mean with the given `variance` per channel: white Gaussian,
        uniform on ``+-sqrt(3 variance)``, or a random binary signal ``+-sqrt(variance)``
        (i.i.d. signs, not an LFSR maximum-length sequence). Generated inputs are clipped to
        ``[u_min, u_max]`` when the plant has limits, and the clipped values are returned.
    variance : float, optional
        Excitation variance (default 1e-3), >= 0.
    noise : NoiseModel, optional
        Additive output noise (see `plants.noise`); no noise when omitted.
    x0 : array_like, shape (nx,), optional
        Initial state; defaults to ``plant.x0``.
    seed : int, numpy.random.Generator or None, optional
        Seed of ``np.random.default_rng(seed)`` (or a generator to use directly). The input
        and the noise use two independent child streams, so changing the noise model does not
        change the generated input.

    Returns
    -------
    u_data : ndarray, shape (T, nu)
    y_data : ndarray, shape (T, ny)
        ``y_data[t] = h(x_t, u_t) + noise_t``.

    Raises
    ------
    TypeError
        If `plant` is not a Plant or `noise` has no ``sample`` method.
    ValueError
        On inconsistent `u` / `T`, an unknown excitation, a negative variance, or a given `u`
        outside the actuator limits.

    Examples
    --------
    The paper's data set for the 2x2 plant: ``u ~ N(0, 1e-3)``, output noise ``N(0, 1e-6)``,
    ``T = 600``.

    >>> from plants import GaussianNoise, paper_lti
    >>> u, y = collect_data(paper_lti(), T=600, noise=GaussianNoise(1e-6), seed=0)
    >>> u.shape, y.shape
    ((600, 2), (600, 2))
    """
    if not isinstance(plant, Plant):
        raise TypeError(f"plant must be a plants.Plant, got {type(plant).__name__}.")
    if noise is None:
        noise = NoNoise()
    if not callable(getattr(noise, "sample", None)):
        raise TypeError(
            f"noise must be a noise model with a sample() method (e.g. GaussianNoise), "
            f"got {type(noise).__name__}."
        )
    if T is not None:
        _check_dim(T, "T", 1, "a positive integer number of samples")
    if seed is not None and not isinstance(seed, (int, np.integer, np.random.Generator)):
        raise TypeError(f"seed must be an int, a numpy Generator or None, got {seed!r}.")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    rng_u, rng_noise = rng.spawn(2)

    if u is not None:
        u_data = plant._check_inputs(u).copy()
        if T is not None and u_data.shape[0] != T:
            raise ValueError(f"T = {T} does not match len(u) = {u_data.shape[0]}.")
        if u_data.shape[0] == 0:
            raise ValueError("u must contain at least one sample.")
        for bound, outside, word in (
            (plant.u_min, u_data < (plant.u_min if plant.u_min is not None else 0), "below u_min"),
            (plant.u_max, u_data > (plant.u_max if plant.u_max is not None else 0), "above u_max"),
        ):
            if bound is not None and outside.any():
                raise ValueError(
                    f"u has entries {word} = {bound.tolist()} (the plant's actuator limits); "
                    "clip it or build the plant without limits."
                )
    else:
        if T is None:
            raise ValueError("pass either an input sequence u or a data length T.")
        if excitation not in _EXCITATIONS:
            raise ValueError(f"excitation must be one of {_EXCITATIONS}, got {excitation!r}.")
        if isinstance(variance, bool) or not isinstance(
            variance, (int, float, np.integer, np.floating)
        ):
            raise TypeError(f"variance must be a real number, got {variance!r}.")
        if not np.isfinite(variance) or variance < 0:
            raise ValueError(f"variance must be finite and >= 0, got {variance!r}.")
        u_data = _excitation(excitation, int(T), plant.nu, float(variance), rng_u)
        lo = -np.inf if plant.u_min is None else plant.u_min
        hi = np.inf if plant.u_max is None else plant.u_max
        u_data = np.clip(u_data, lo, hi)

    _, y_clean = plant.simulate_open_loop(u_data, x0=x0)
    e = np.asarray(noise.sample(u_data.shape[0], plant.ny, plant.dt, rng_noise, t0=0))
    if e.shape != y_clean.shape:
        raise ValueError(f"noise.sample returned shape {e.shape}, expected {y_clean.shape}.")
    return u_data, y_clean + e
