"""Running independent tasks serially, in local processes or on a Dask cluster.

Every task is a plain picklable object handed to a module-level function, and every random
draw inside it comes from seeds the task carries, so the three ways of running give the same
numbers (the tests compare them).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

__all__ = ["run_tasks", "show_progress", "worker_pool"]


def show_progress(quiet: bool) -> bool:
    """A progress bar only for a person watching: not with ``--quiet``, not into a pipe.

    Parameters
    ----------
    quiet : bool
        The command's ``--quiet`` flag.

    Returns
    -------
    bool
        True when ``quiet`` is false and stderr is a terminal.
    """
    return not quiet and sys.stderr.isatty()


def _bar(total: int, desc: str, progress: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not progress, leave=False, file=sys.stderr)


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    workers: int = 1,
    dask: str | None = None,
    progress: bool = False,
    desc: str = "",
    pool: ProcessPoolExecutor | None = None,
) -> list:
    """``[fn(t) for t in tasks]``, in order, serially or in parallel.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled by name for other processes).
    tasks : sequence
        Its arguments, one per call.
    workers : int
        1: in this process. More: a pool of that many spawned processes.
    dask : str, optional
        Address of a running ``dask.distributed`` scheduler (``tcp://host:8786``) or a
        ``Client`` to use instead of local processes (needs the ``dask`` extra).
    progress : bool
        Show a tqdm bar on stderr.
    desc : str
        Label of the bar.
    pool : ProcessPoolExecutor, optional
        With ``workers > 1``: run in this pool (see :func:`worker_pool`) instead of a new
        one, so that its processes keep what they built (imports, controllers) from
        earlier calls.

    Returns
    -------
    list
        The results in the order of ``tasks``. The first task that raises stops the run and
        its exception propagates (pending tasks are cancelled).

    Examples
    --------
    >>> run_tasks(abs, [-1, 2, -3])
    [1, 2, 3]
    """
    tasks = list(tasks)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if dask is not None:
        return _run_dask(fn, tasks, dask, progress, desc)
    if workers == 1 or len(tasks) <= 1:
        out = []
        with _bar(len(tasks), desc, progress) as bar:
            for t in tasks:
                out.append(fn(t))
                bar.update()
        return out
    if pool is not None:
        return _run_pool(pool, fn, tasks, progress, desc)
    with worker_pool(min(workers, len(tasks))) as own:
        return _run_pool(own, fn, tasks, progress, desc)


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes for :func:`run_tasks` (use it as a context).

    Parameters
    ----------
    workers : int
        Processes (at least 1).

    Returns
    -------
    ProcessPoolExecutor
        With the ``spawn`` start method; its workers run BLAS single-threaded.

    Raises
    ------
    ValueError
        If ``workers`` is below 1.
    """
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    # the solver problems are small: BLAS threads in every worker only compete for the cores
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    # spawn, not fork: CasADi's loaded compiled code and solver threads do not survive a fork
    # reliably
    return ProcessPoolExecutor(workers, mp_context=get_context("spawn"))


def _run_pool(pool: ProcessPoolExecutor, fn, tasks: list, progress: bool, desc: str) -> list:
    out: list = [None] * len(tasks)
    futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
    try:
        with _bar(len(tasks), desc, progress) as bar:
            for fut in as_completed(futures):
                out[futures[fut]] = fut.result()
                bar.update()
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
    return out


def _run_dask(fn, tasks, address, progress: bool, desc: str) -> list:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError as exc:
        raise ValueError("--dask needs dask.distributed: pip install 'deepc-casadi[dask]'") from exc
    own = not isinstance(address, Client)
    client = Client(address) if own else address
    try:
        futures = client.map(fn, tasks, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(tasks)
        try:
            with _bar(len(tasks), desc, progress) as bar:
                for fut in dask_completed(futures):
                    out[index[fut.key]] = fut.result()
                    bar.update()
        except BaseException:
            client.cancel(futures)
            raise
        return out
    finally:
        if own:
            client.close()
