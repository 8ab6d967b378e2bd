"""Threads, forked processes and concurrent builds (issue 23, items 2-4).

* one controller called from several threads gives each caller its own answer (a lock
  serializes the per-step state), as does one controller per thread;
* a controller built in a parent works in a child made by ``fork`` (multiprocessing's
  fork start method, the experiments' runner with fork), also when another thread of the
  parent was inside a step at fork time; the OpenMP runtime of proxsuite does not hang there;
* threads building different controllers at once into an empty cache all get correct
  compiled functions, and nothing is written into the working directory.
"""

import copy
import multiprocessing as mp
import os
import pickle
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.codegen import find_compiler
from deepc_casadi.presets import RECOMMENDED_LTI as SETTINGS

T_INI = SETTINGS["T_ini"]


def _windows(u, y, count, seed, scale=0.05):
    """``count`` different windows (past data from the record, a random reference)."""
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, u.shape[0] - T_INI, size=count)
    refs = rng.uniform(-scale, scale, size=(count, y.shape[1]))  # near the regulated point
    return [(u[k : k + T_INI], y[k : k + T_INI], r) for k, r in zip(starts, refs, strict=True)]


def _serial(ctrl, windows):
    out = []
    for w in windows:
        s = ctrl.solve(*w)
        out.append((s.status, s.u.copy(), s.cost))
    return out


def _same(got, want):
    """Same status, and a solved plan equal to the serial one (up to solver tolerance: the
    warm starts differ with the order of the calls)."""
    (st, u, cost), (st0, u0, cost0) = got, want
    if st0 != "solved" or st != "solved":
        return st == st0 or st != "solved"
    return np.allclose(u, u0, rtol=1e-5, atol=1e-6) and np.isclose(cost, cost0, rtol=1e-5)


def _run_threads(target, n):
    errors = []

    def wrapped(i):
        try:
            target(i)
        except BaseException as err:  # collected and re-raised in the test's thread
            errors.append(err)

    threads = [threading.Thread(target=wrapped, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]


def test_shared_controller_gives_each_thread_its_own_answer(paper_data):
    """4 threads x 60 solves on ONE controller: every "solved" answer is the serial answer
    of that thread's own window (before the lock, up to half carried the other thread's)."""
    _, u, y = paper_data
    shared = DeePC(u, y, **SETTINGS)
    windows = [_windows(u, y, 60, seed) for seed in range(4)]
    ref = DeePC(u, y, **SETTINGS)
    want = [_serial(ref, w) for w in windows]
    got = [[None] * 60 for _ in range(4)]

    def work(i):
        for j, w in enumerate(windows[i]):
            s = shared.solve(*w)
            got[i][j] = (s.status, s.u.copy(), s.cost)

    _run_threads(work, 4)
    wrong = [(i, j) for i in range(4) for j in range(60) if not _same(got[i][j], want[i][j])]
    assert wrong == []
    assert sum(g[0] == "solved" for row in got for g in row) >= 200


def test_make_step_from_threads_and_one_controller_per_thread(paper_data):
    """make_step (which calls solve under the same re-entrant lock) on a shared controller,
    and one controller per thread, both give the serial inputs."""
    _, u, y = paper_data
    windows = [_windows(u, y, 30, 10 + seed) for seed in range(4)]
    ref = DeePC(u, y, **SETTINGS)
    want = [[ref.solve(*w).u[0].copy() for w in ws] for ws in windows]
    shared = DeePC(u, y, **SETTINGS)
    own = [DeePC(u, y, **SETTINGS) for _ in range(4)]
    for ctrl_of in (lambda i: shared, lambda i: own[i]):
        got = [[None] * 30 for _ in range(4)]

        def work(i, ctrl_of=ctrl_of, got=got):
            for j, w in enumerate(windows[i]):
                got[i][j] = ctrl_of(i).make_step(*w)

        _run_threads(work, 4)
        for i in range(4):
            np.testing.assert_allclose(got[i], want[i], rtol=1e-5, atol=1e-6)


def test_locked_controller_still_pickles_and_copies(paper_data):
    """The lock is not part of the pickled state (``__reduce__`` rebuilds the controller)."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, **SETTINGS)
    w = _windows(u, y, 1, 3)[0]
    want = ctrl.solve(*w).u  # the lock now exists
    for other in (pickle.loads(pickle.dumps(ctrl)), copy.deepcopy(ctrl)):
        np.testing.assert_allclose(other.solve(*w).u, want, rtol=1e-7, atol=1e-9)


# ------------------------------------------------------------------------------ fork
_PARENT: dict = {}


def _child_solves(i):
    ctrl, windows = _PARENT["ctrl"], _PARENT["windows"]
    s = ctrl.solve(*windows[i])
    return s.status, s.u


def _fork_pool_answers(tasks):
    ctx = mp.get_context("fork")
    with ctx.Pool(2) as pool:
        res = pool.map_async(_child_solves, tasks)
        return res.get(timeout=120)  # a hang in a child fails here instead of blocking


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
@pytest.mark.parametrize("solver", ["proxqp", "osqp", "daqp"])
def test_controller_used_in_forked_children(paper_data, solver):
    """Built and used in the parent, then solved in a fork Pool: the children's answers are
    the parent's. The ℓ1 dual far from the data's operating point (references ±1) keeps
    proxsuite iterating long enough to start its OpenMP pool in the parent (before the fix
    the proxqp children hung)."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=T_INI, horizon=12, solver=solver)
    windows = _windows(u, y, 4, 21, scale=1.0)
    want = [ctrl.solve(*w) for w in windows]
    _PARENT.update(ctrl=ctrl, windows=windows)
    got = _fork_pool_answers(range(4))
    for (st, uu), s in zip(got, want, strict=True):
        assert st == s.status
        np.testing.assert_allclose(uu, s.u, rtol=1e-5, atol=1e-6)


def _dask_child_solves(ctrl, window):
    s = ctrl.solve(*window)
    return s.status, s.u


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_the_dask_path_with_forked_workers(paper_data):
    """The experiments' Dask path with workers made by ``fork`` (dask's default is spawn):
    a controller sent to a forked worker answers as in the parent, through the runner."""
    import dask
    import dask.distributed as distributed  # a test dependency: fail, never skip

    from deepc_casadi.experiments.runner import run_tasks

    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=T_INI, horizon=12, solver="proxqp")
    windows = _windows(u, y, 3, 31, scale=1.0)
    want = [ctrl.solve(*w) for w in windows]  # the parent's OpenMP pool runs before the fork
    _PARENT.update(ctrl=ctrl, windows=windows)
    with dask.config.set({"distributed.worker.multiprocessing-method": "fork"}):
        with distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None
        ) as cluster:
            with distributed.Client(cluster) as client:
                # a forked worker holds what the parent had at fork time (spawn would not)
                inherited = client.run(lambda: "ctrl" in _PARENT)
                assert list(inherited.values()) == [True]
                got = client.gather(
                    [client.submit(_dask_child_solves, ctrl, w, pure=False) for w in windows]
                )
            runner = run_tasks(_child_solves, range(3), dask=cluster.scheduler_address)
    for (st, uu), (st2, uu2), s in zip(got, runner, want, strict=True):
        assert st == st2 == s.status
        np.testing.assert_allclose(uu, s.u, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(uu2, s.u, rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_fork_while_another_thread_is_inside_a_step(paper_data):
    """A thread of the parent holds the controller's lock when the fork happens: the child
    gets a fresh lock (and a reset controller) instead of waiting for ever."""
    from deepc_casadi.concurrency import object_lock

    _, u, y = paper_data
    ctrl = DeePC(u, y, **SETTINGS)
    w = _windows(u, y, 1, 5)[0]
    want = ctrl.solve(*w)
    inside, leave = threading.Event(), threading.Event()

    def hold():
        with object_lock(ctrl):
            inside.set()
            leave.wait(60)

    t = threading.Thread(target=hold)
    t.start()
    inside.wait(10)
    try:
        _PARENT.update(ctrl=ctrl, windows=[w])
        ((st, uu),) = _fork_pool_answers([0])
    finally:
        leave.set()
        t.join()
    assert st == want.status
    np.testing.assert_allclose(uu, want.u, rtol=1e-5, atol=1e-6)


PROXSUITE_FORK = """
import os, signal, numpy as np, proxsuite
import deepc_casadi  # noqa: F401  (importing the library makes forked children safe)
n = 300
rng = np.random.default_rng(0)
M = rng.normal(size=(n, n))
H, g, C = M @ M.T + np.eye(n), rng.normal(size=n), rng.normal(size=(n, n))
qp = proxsuite.proxqp.dense.QP(n, 0, n)
qp.init(H, g, None, None, C, -np.ones(n), np.ones(n))
qp.solve()
pid = os.fork()
if pid == 0:
    signal.alarm(30)  # a hang dies of SIGALRM: exit status 14
    qp.solve()
    os._exit(0 if qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED else 3)
_, status = os.waitpid(pid, 0)
print(os.waitstatus_to_exitcode(status))
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_proxsuite_openmp_does_not_hang_in_a_forked_child():
    """The reviewed hang: proxsuite's OpenMP pool, started in the parent, waited for its
    threads (not copied by fork) in the child. With OMP_NUM_THREADS unset (2 cores)."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    out = subprocess.run(
        [sys.executable, "-c", PROXSUITE_FORK], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "0", "the child hung (-14) or failed"


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_experiments_runner_with_the_fork_start_method(paper_data, monkeypatch):
    """``run_tasks`` with a fork pool (as a user's own pool would be) over a controller made
    in the parent gives the serial results."""
    from deepc_casadi.experiments import runner

    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=T_INI, horizon=12)
    windows = _windows(u, y, 4, 31, scale=1.0)
    _PARENT.update(ctrl=ctrl, windows=windows)
    serial = runner.run_tasks(_child_solves, range(4))
    monkeypatch.setattr(runner, "get_context", lambda method: mp.get_context("fork"))
    forked = runner.run_tasks(_child_solves, range(4), workers=2)
    for (st, uu), (st0, u0) in zip(forked, serial, strict=True):
        assert st == st0
        np.testing.assert_allclose(uu, u0, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------------ builds
@pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")
def test_eight_threads_build_different_controllers_into_an_empty_cache(
    paper_data, tmp_path, monkeypatch
):
    """8 threads, 8 different problems, one empty cache: every build compiles, matches the
    VM, and nothing lands in the working directory (the old os.chdir did both wrong)."""
    _, u, y = paper_data
    cache, cwd = tmp_path / "cache", tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.setenv("DEEPC_CASADI_CACHE", str(cache))
    monkeypatch.chdir(cwd)
    ctrls = [None] * 8
    barrier = threading.Barrier(8)

    def build(i):
        barrier.wait(30)
        ctrls[i] = DeePC(u, y, T_ini=T_INI, horizon=6 + i)

    _run_threads(build, 8)
    assert os.listdir(cwd) == []
    assert len([p for p in cache.iterdir() if not p.name.startswith(".")]) == 8
    assert not [p for p in cache.iterdir() if p.name.startswith(".")]
    rng = np.random.default_rng(1)
    for c in ctrls:
        assert c.codegen_compiled
        vm = c.form.eval_fn
        p = rng.normal(size=vm.numel_in(0))
        p[-2:] = np.abs(p[-2:]) + 0.1
        c.evaluator.arg[:] = p
        np.testing.assert_allclose(c.evaluator().copy(), np.ravel(vm(p)), rtol=1e-12, atol=1e-12)


def test_single_thread_step_cost_of_the_lock():
    """The lock's cost per call, measured on a bare method: far below a step (~100 µs)."""
    from deepc_casadi.concurrency import serialized

    class Plain:
        def f(self):
            return 1

    class Locked:
        @serialized
        def f(self):
            return 1

    def per_call(obj, n=20000):
        t0 = time.perf_counter()
        for _ in range(n):
            obj.f()
        return (time.perf_counter() - t0) / n

    a, b = Plain(), Locked()
    extra = min(per_call(b) - per_call(a) for _ in range(3))
    assert extra < 20e-6
