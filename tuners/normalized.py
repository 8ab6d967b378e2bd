"""The data-length normalization of Mattsson, Bonassi, Breschi and Schön (IEEE L-CSS 2024).

Regularized DeePC with ``λ‖g‖²`` equals an indirect (SPC-like) predictive controller whose
uncertainty slack is penalised by ``λ/Nc``, ``Nc`` the number of data columns. With a fixed λ
the implied penalty therefore vanishes as the data grow; ``λ = β·Nc`` keeps the implied
problem the same for every data length. :class:`DataNormalizedTuner` applies this to a fixed
β or to any tuner tuned at a reference data length.
"""

from __future__ import annotations

from deepc_casadi import Tuner, validation

__all__ = ["DataNormalizedTuner"]


def _check_columns(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) and not hasattr(value, "__index__"):
        raise TypeError(f"{name} must be a positive integer number of data columns, got {value!r}")
    if int(value) < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


class DataNormalizedTuner:
    """λ_g scaled with the number of data columns: ``λ = β·Nc``.

    Parameters
    ----------
    inner : float or Tuner
        A float: ``β`` itself, and every step proposes ``β·nc``. A tuner: its proposal is read
        as ``β·nc_ref`` (it was tuned on data with ``nc_ref`` columns) and rescaled to
        ``proposal · nc / nc_ref``. Its ``lambda_y`` (if any) is passed through unchanged.
    nc : int
        Data columns of the controller this tuner serves (``DeePC.Nc``).
    nc_ref : int, optional
        Data columns at which ``inner`` was tuned (required with a tuner; not allowed with a
        float).

    Raises
    ------
    TypeError
        If ``inner`` is neither a number nor a :class:`~deepc_casadi.Tuner`, or a column
        count is not an integer.
    ValueError
        If β is not finite and > 0, a column count is < 1, or ``nc_ref`` is missing (tuner)
        or given (float).

    Examples
    --------
    >>> from tuners import FixedTuner
    >>> round(DataNormalizedTuner(1e-4, nc=600).propose(0, None), 12)
    0.06
    >>> DataNormalizedTuner(FixedTuner(0.03), nc=1200, nc_ref=600).propose(0, None)  # 2x data
    0.06
    """

    def __init__(self, inner: float | Tuner, nc: int, nc_ref: int | None = None) -> None:
        self.nc = _check_columns(nc, "nc")
        if isinstance(inner, Tuner):
            if nc_ref is None:
                raise ValueError("nc_ref is required with a tuner: the columns it was tuned at")
            self.inner, self.beta = inner, None
            self.nc_ref = _check_columns(nc_ref, "nc_ref")
        elif isinstance(inner, (int, float)) or hasattr(inner, "__float__"):
            if nc_ref is not None:
                raise ValueError("nc_ref is only for a tuner: a float inner is beta itself")
            self.inner, self.nc_ref = None, None
            self.beta = validation.check_positive(inner, "beta")
        else:
            raise TypeError(f"inner must be beta (a float) or a Tuner, got {type(inner).__name__}")
        self.history: list[float] = []

    @property
    def lambda_y(self) -> float | None:
        """The inner tuner's λ_y (None: the controller's own)."""
        return getattr(self.inner, "lambda_y", None)

    def reset(self) -> None:
        """Forget a previous run (and reset the inner tuner)."""
        self.history = []
        if self.inner is not None:
            self.inner.reset()

    def propose(self, t: int, history) -> float:
        """``β·nc``, or the inner tuner's proposal times ``nc / nc_ref``.

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far (passed to the inner tuner).

        Returns
        -------
        float
            λ_g of this step.
        """
        if self.inner is None:
            lam = self.beta * self.nc
        else:
            lam = float(self.inner.propose(t, history)) * self.nc / self.nc_ref
        self.history.append(lam)
        return lam

    def observe(self, t: int, history) -> None:
        """Pass the outcome to the inner tuner.

        Parameters
        ----------
        t : int
            Step just completed.
        history : ClosedLoopHistory
            The run so far.
        """
        if self.inner is not None:
            self.inner.observe(t, history)
