"""Loaders with limits, errors that name their argument, bounded memory (issue 23, items 6-8).

Every case of the review that ended in a bare numpy/nanobind/OSQP message, an uncaught
MemoryError or OverflowError, or was silently accepted, now raises a ValueError/TypeError
naming the argument.
"""

import io
import json
import math
import tracemalloc
import zipfile

import numpy as np
import pytest

from tuners import SarsaTuner


# ------------------------------------------------------------------ item 6: Q-table loader
def _saved(tmp_path):
    t = SarsaTuner(window=5, bins=(7, 9), actions=[0.01, 0.02, 0.03, 0.04], ranges=(1.0, 2.0))
    t.q[:] = np.random.default_rng(0).normal(size=t.q.shape)
    path = tmp_path / "q.npz"
    t.save(path)
    return path


def _members(path):
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def _write_zip(path, members):
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _npy(arr=None, header=None, data=b""):
    buf = io.BytesIO()
    if header is None:
        np.lib.format.write_array(buf, np.asarray(arr), allow_pickle=False)
    else:
        np.lib.format.write_array_header_1_0(buf, header)
        buf.write(data)
    return buf.getvalue()


def test_zip_bomb_is_refused_before_it_is_inflated(tmp_path):
    """A sub-megabyte file whose hyperparameter member inflates to 400 MB: refused from the
    zip directory's sizes, with little memory (the review saw 85 -> 848 MiB and 6.5 s)."""
    members = _members(_saved(tmp_path))
    members["hyper.npy"] = _npy(header={"descr": "<U1", "fortran_order": False, "shape": ()})
    members["hyper.npy"] += b"\0" * (400 << 20)
    bomb = _write_zip(tmp_path / "bomb.npz", members)
    assert bomb.stat().st_size < 1 << 20
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match="'hyper' claims"):
            SarsaTuner.load(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 << 20


def test_header_claiming_a_huge_shape_is_refused_without_allocating(tmp_path):
    """q's .npy header says (10⁶, 10⁶, 101): a ValueError naming the shape, no MemoryError."""
    members = _members(_saved(tmp_path))
    shape = (10**6, 10**6, 101)
    members["q.npy"] = _npy(header={"descr": "<f8", "fortran_order": False, "shape": shape})
    path = _write_zip(tmp_path / "huge.npz", members)
    with pytest.raises(ValueError, match=r"'q' has shape \(1000000, 1000000, 101\)"):
        SarsaTuner.load(path)


def test_member_shorter_than_its_header_and_pickled_objects_are_refused(tmp_path):
    members = _members(_saved(tmp_path))
    short = dict(members, **{"q.npy": _npy(np.zeros((7, 9, 4)))[:-80]})
    with pytest.raises(ValueError, match="'q' holds .* data bytes where its header announces"):
        SarsaTuner.load(_write_zip(tmp_path / "short.npz", short))
    obj = dict(
        members, **{"q.npy": _npy(header={"descr": "|O", "fortran_order": False, "shape": (2,)})}
    )
    with pytest.raises(ValueError, match="'q' has dtype object"):
        SarsaTuner.load(_write_zip(tmp_path / "obj.npz", obj))


def test_visit_counts_beyond_int64_are_refused(tmp_path):
    """uint64 counts of 2⁶³ used to load and turn negative."""
    members = _members(_saved(tmp_path))
    visits = np.zeros((7, 9, 4), dtype=np.uint64)
    visits[0, 0, 0] = 2**63
    members["visits.npy"] = _npy(visits)
    with pytest.raises(ValueError, match="visit count"):
        SarsaTuner.load(_write_zip(tmp_path / "visits.npz", members))


@pytest.mark.parametrize(
    "key, value",
    [
        ("learn", "no"),
        ("explore", 1),
        ("window", 10**12),
        ("window", 2.0),
        ("decide_every", 0),
        ("alpha", "0.5"),
        ("epsilon", None),
        ("seed", -1),
        ("seed", 1.5),
        ("reward", 3),
        ("min_visits", -1),
        ("q_init", "x"),
    ],
)
def test_every_hyperparameter_is_type_and_range_checked(tmp_path, key, value):
    """``learn="no"`` loaded as True, ``window=10¹²`` was accepted: now each names itself."""
    members = _members(_saved(tmp_path))
    with zipfile.ZipFile(tmp_path / "q.npz") as zf, zf.open("hyper.npy") as f:
        hyper = json.loads(str(np.lib.format.read_array(f)))
    hyper[key] = value
    members["hyper.npy"] = _npy(np.array(json.dumps(hyper)))
    with pytest.raises(ValueError, match=f"hyperparameter {key} must be"):
        SarsaTuner.load(_write_zip(tmp_path / "bad.npz", members))


def test_limited_reader_round_trip_is_exact(tmp_path):
    path = _saved(tmp_path)
    t = SarsaTuner.load(path)
    with np.load(path) as z:
        np.testing.assert_array_equal(t.q, z["q"])
        np.testing.assert_array_equal(t.visits, z["visits"])


# ------------------------------------------------------------------ item 8: bounded memory
def test_sarsa_diagnostics_are_a_ring_buffer():
    """Over a long deployment only the latest ``history`` decisions are kept, and they are
    the same as the tail of an unbounded record (the learning is unchanged)."""
    rng = np.random.default_rng(3)
    feats = rng.uniform(0, 1, size=(3000, 2))
    kw = dict(actions=[0.01, 0.02, 0.03], bins=(5, 5), ranges=(1.0, 1.0), seed=4)
    short, full = SarsaTuner(**kw, history=500), SarsaTuner(**kw, history=None)
    for nu, m in feats:
        short.decide(nu, m)
        full.decide(nu, m)
    assert len(short.reward_history) == 500 and len(full.reward_history) == 3000
    for name in ("reward_history", "feature_history", "state_history", "action_history"):
        np.testing.assert_array_equal(getattr(short, name), getattr(full, name)[-500:])
    np.testing.assert_array_equal(short.q, full.q)
    assert SarsaTuner().history is not None  # bounded by default


def test_sarsa_memory_stays_flat_over_a_long_deployment():
    t = SarsaTuner(actions=[0.01, 0.02], bins=(3, 3), ranges=(1.0, 1.0), seed=0, history=1000)
    for _ in range(2000):
        t.decide(0.3, 0.4)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for _ in range(20000):
            t.decide(0.3, 0.4)
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert grown < 200_000, grown  # 20 000 more decisions kept would be several MB
    assert math.isfinite(t.q.sum())


# ------------------------------------------------------------------ item 7: named errors
def _data():
    from plants import GaussianNoise, collect_data, paper_lti

    plant = paper_lti()
    u, y = collect_data(plant, T=200, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    return plant, u, y


def _deepc(**kw):
    from deepc_casadi import DeePC

    _, u, y = _data()
    return DeePC(u, y, T_ini=2, horizon=6, reg_g="l2", codegen=False, **kw)


def _simulate(**kw):
    from deepc_casadi import simulate

    plant, u, y = _data()
    return simulate(plant, _deepc(), **{"steps": 5, **kw})


NAMED = [
    (
        "lambda_g = 10**400",
        lambda: _deepc(lambda_g=10**400),
        ValueError,
        "lambda_g must be a finite",
    ),
    ("x0 = 'zero'", lambda: _simulate(x0="zero"), TypeError, "x0 must hold nx = 2 finite"),
    ("seed = -1", lambda: _simulate(seed=-1), ValueError, "seed must be an integer >= 0"),
    ("steps = 10**12", lambda: _simulate(steps=10**12), ValueError, "steps = 1000000000000 needs"),
    (
        "proxqp max_iter = 1.5",
        lambda: _deepc(solver_options={"max_iter": 1.5}),
        TypeError,
        "solver='proxqp': max_iter must be an integer >= 1, got 1.5",
    ),
    (
        "proxqp eps_abs = 'x'",
        lambda: _deepc(solver_options={"eps_abs": "x"}),
        TypeError,
        "solver='proxqp': eps_abs must be a finite number >= 0, got 'x'",
    ),
    (
        "osqp eps_abs = -1",
        lambda: _deepc(solver="osqp", solver_options={"eps_abs": -1}),
        ValueError,
        "solver='osqp': eps_abs must be a finite number >= 0, got -1",
    ),
    (
        "proxqp eps_abs = nan",
        lambda: _deepc(solver_options={"eps_abs": float("nan")}),
        ValueError,
        "solver='proxqp': eps_abs must be a finite number >= 0, got nan",
    ),
    (
        "proxqp max_iter = -5",
        lambda: _deepc(solver_options={"max_iter": -5}),
        ValueError,
        "solver='proxqp': max_iter must be an integer >= 1, got -5",
    ),
    (
        "daqp iter_limit = True",
        lambda: _deepc(solver="daqp", solver_options={"iter_limit": True}),
        TypeError,
        "solver='daqp': iter_limit must be an integer >= 1, got True",
    ),
    (
        "proxqp dense_backend typo",
        lambda: _deepc(solver_options={"dense_backend": "ldlt"}),
        ValueError,
        "dense_backend must be one of 'auto', 'Automatic'",
    ),
    (
        "complex A in from_matrices",
        lambda: __import__("plants").from_matrices(
            np.eye(2) * (1 + 1j), np.ones((2, 1)), np.ones((1, 2))
        ),
        TypeError,
        "A must be real, got complex values",
    ),
]


@pytest.mark.parametrize("call, exc, match", [c[1:] for c in NAMED], ids=[c[0] for c in NAMED])
def test_every_case_of_the_review_names_its_argument(call, exc, match):
    import re

    with pytest.raises(exc, match=re.escape(match)):
        call()


def test_unknown_clarabel_option_is_refused_and_a_known_one_reaches_it():
    qpsolvers = pytest.importorskip("qpsolvers")
    if "clarabel" not in qpsolvers.available_solvers:
        pytest.skip("clarabel is not installed")
    with pytest.raises(ValueError, match=r"solver='clarabel': unknown option\(s\) \['tol_gapp'\]"):
        _deepc(solver="clarabel", solver_options={"tol_gapp": 1e-9})
    with pytest.raises(ValueError, match="tol_gap_abs is NaN"):
        _deepc(solver="clarabel", solver_options={"tol_gap_abs": float("nan")})
    _, u, y = _data()
    sol = _deepc(solver="clarabel", solver_options={"tol_gap_abs": 1e-9}).solve(
        u[:2], y[:2], [0, 0]
    )
    assert sol.solved


@pytest.mark.parametrize("name", ["proxqp", "osqp", "daqp"])
def test_each_backend_declares_and_checks_its_own_options(name):
    """The backend classes hold their option rules (not validation.py): their defaults pass
    their own checks, every checked option is a known name, and a backend built directly
    refuses a bad value as DeePC does."""
    from deepc_casadi.backends import _NATIVE

    cls = _NATIVE[name]
    assert cls.check_options(cls.defaults) == cls.defaults
    assert set(cls.option_checks) <= cls.option_names() | cls.option_aliases
    with pytest.raises(ValueError, match=f"solver={name!r}: unknown option"):
        cls({"no_such_option": 1})
    int_opt = next(k for k, o in cls.option_checks.items() if o.kind == "int")
    with pytest.raises(TypeError, match=f"{int_opt} must be an integer"):
        cls({int_opt: 2.5})
