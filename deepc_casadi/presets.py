"""Named controller settings used by the demo, the studies and the benchmarks.

Plain keyword dictionaries for :class:`deepc_casadi.DeePC` (so they stay data: the core does
not import the plants). See ``docs/closed_loop.md`` for how they behave.

>>> from deepc_casadi.presets import PAPER_LTI
>>> PAPER_LTI["lambda_g"], PAPER_LTI["reg_g"]
(0.03, 'l1')
"""

from __future__ import annotations

__all__ = ["PAPER_LTI", "PAPER_LOW_RANK", "RECOMMENDED_LTI", "FIEDLER_SPRING"]

PAPER_LTI = dict(
    T_ini=2, horizon=12, Q=100.0, R=1.0, lambda_g=0.03, lambda_y=1e4, reg_g="l1", reg_y="l1"
)
"""The S-DeePC paper's settings for its 2×2 system (T_ini = 2, N = 12, Q = 100, R = 1,
ℓ1 with λ_g = 0.03; λ_y = 1e4 with an ℓ1 slack)."""

PAPER_LOW_RANK = dict(PAPER_LTI, hankel_rank="auto", order=2)
"""The paper's settings with its low-rank step (eq. "DeePC"): the data replaced by the
Cadzow approximation whose Hankel matrix has rank ``m·L + n``, ``n = 2`` (the 2×2 plant's
order); it regulates the paper's plant where the raw data drift (docs/closed_loop.md)."""

RECOMMENDED_LTI = dict(PAPER_LTI, R=10.0, lambda_g=1e6, reg_g="projection")
"""Settings that regulate ``paper_lti()`` on the paper's data (docs/closed_loop.md §2): the
projection regularizer with a large weight, i.e. close to the least-squares predictor."""

FIEDLER_SPRING = dict(
    T_ini=4,
    horizon=40,
    Q=1.0,
    R=0.1,
    lambda_g=1.0,
    reg_g="l2",
    lambda_y=1e4,
    reg_y="l2",
    u_min=-0.7,
    u_max=0.7,
)
"""Fiedler & Lucia (ECC 2021) for the triple-mass-spring, motors bounded to ±0.7 rad."""
