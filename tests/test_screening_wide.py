"""The screening's wide start (deepc_casadi/backends/screening.py, ``WIDE_RETRY``): after a step
that needed every row, the next step's first working set is every row, but every
WIDE_RETRY-th step and while wide starts took no more iterations than small ones; the
answers are those of the screening without the rule."""

from __future__ import annotations

import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.backends import screening
from deepc_casadi.backends.proxqp import ProxQPBackend
from deepc_casadi.backends.screening import ScreenedBackend
from plants import zoo


def _backend() -> ScreenedBackend:
    return ScreenedBackend(lambda rows, bounded=False: ProxQPBackend(), np.arange(4))


@pytest.mark.parametrize(
    "steps, iters, wide",
    [
        (0, [None, None], False),  # the last step did not need every row
        (1, [None, None], True),
        (3, [None, None], True),
        (screening.WIDE_RETRY, [None, None], False),  # a small start again
        (screening.WIDE_RETRY + 1, [None, None], True),
        (1, [10.0, 20.0], False),  # wide starts took more iterations
        (1, [20.0, 10.0], True),
        (1, [None, 5.0], True),
    ],
)
def test_when_a_step_starts_wide(steps, iters, wide):
    be = _backend()
    be._wide_steps, be._start_iters = steps, list(iters)
    assert be._start_wide() is wide


def test_the_mean_halves_the_weight_of_older_steps_and_reset_forgets():
    be = _backend()
    be._count_start(True, 10)
    be._count_start(True, 30)
    be._count_start(False, 7)
    assert be._start_iters == [7.0, 20.0]
    be._wide_steps = 2
    be.reset()
    assert be._wide_steps == 0 and be._start_iters == [None, None]


def _run(case, windows, monkeypatch, retry):
    monkeypatch.setattr(screening, "WIDE_RETRY", retry)
    ctrl = DeePC(**case.deepc_kwargs("l1"), solver="proxqp")
    be = ctrl._stepper.backends[0][0]
    be = getattr(be, "_inner", be)
    out, wide_firsts = [], 0
    for w in windows:
        sol = ctrl.solve(*w)
        info = be.last_info
        n_all = be._Cd.shape[0]
        wide_firsts += info.get("rounds") == 1 and info.get("rows", 0) > 0.8 * n_all
        out.append(sol)
    return out, wide_firsts


def test_coupled_masses_start_wide_and_answer_as_without(monkeypatch):
    """coupled masses' windows need nearly every row (593 of 673): with the rule some steps
    are answered by a wide first set in one round; every answer is certified and has the
    cost of the screening without the rule (WIDE_RETRY = 1: never wide)."""
    case = zoo.build("coupled-masses")
    windows = list(zoo.replay_windows(case, 6))
    with_rule, wide = _run(case, windows, monkeypatch, 4)
    without, wide_off = _run(case, windows, monkeypatch, 1)
    assert wide > wide_off, (wide, wide_off)
    for a, b in zip(with_rule, without, strict=True):
        assert a.status == b.status == "solved"
        assert a.cost == pytest.approx(b.cost, rel=1e-8)
