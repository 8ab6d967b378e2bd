"""Thread and process safety of the objects that keep per-step state.

:func:`serialized` makes a method hold its object's re-entrant lock while it runs, so calls
from several threads on one object run one after the other (a method may call another
serialized method of the same object: the lock is an :class:`threading.RLock`). The lock
is created on first use and is not part of the object's pickled state.

In a child made by ``fork`` (``multiprocessing``'s default start method on Linux) only the
forking thread survives. Two things are repaired there before any other code runs:

* the OpenMP runtime that proxsuite links (libgomp) keeps the parent's thread pool, whose
  threads are gone, and its next parallel region waits for them for ever; the child's
  OpenMP is set to one thread (:func:`limit_openmp`), which never enters that pool;
* a lock held by a thread of the parent at fork time would stay held for ever: the object
  gets a new lock and its ``reset()`` (its per-step state may be half written).

Examples
--------
>>> import threading
>>> from deepc_casadi.concurrency import serialized
>>> class Counter:
...     def __init__(self):
...         self.n = 0
...     @serialized
...     def add(self, k):
...         for _ in range(k):
...             self.n += 1
>>> c = Counter()
>>> ts = [threading.Thread(target=c.add, args=(1000,)) for _ in range(4)]
>>> for t in ts: t.start()
>>> for t in ts: t.join()
>>> c.n
4000
"""

from __future__ import annotations

import ctypes
import functools
import os
import threading
import weakref
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["serialized", "object_lock", "limit_openmp"]

F = TypeVar("F", bound=Callable[..., Any])
_LOCK = "_deepc_lock"
# creating an object's lock must itself be atomic: two first calls could make two locks
_CREATE = threading.Lock()


def object_lock(obj: object) -> threading.RLock:
    """The re-entrant lock that :func:`serialized` methods of ``obj`` hold.

    Parameters
    ----------
    obj : object
        Any object with a ``__dict__``.

    Returns
    -------
    threading.RLock
        Created on first use, then always the same for ``obj``.
    """
    lock = obj.__dict__.get(_LOCK)
    if lock is None:
        with _CREATE:
            lock = obj.__dict__.get(_LOCK)
            if lock is None:
                lock = obj.__dict__[_LOCK] = threading.RLock()
                _locked.add(obj)
    return lock


def serialized(method: F) -> F:
    """Decorate a method so that it runs holding its object's lock (:func:`object_lock`).

    Parameters
    ----------
    method : callable
        ``method(self, ...)``.

    Returns
    -------
    callable
        The same method, serialized per object.
    """

    @functools.wraps(method)
    def locked(self, *args, **kwargs):
        lock = self.__dict__.get(_LOCK) or object_lock(self)
        with lock:
            return method(self, *args, **kwargs)

    return locked  # type: ignore[return-value]


_locked: weakref.WeakSet = weakref.WeakSet()


def _openmp_runtimes() -> list[ctypes.CDLL]:
    """The OpenMP runtimes loaded in this process (read from ``/proc/self/maps``)."""
    names = set()
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            for line in f:
                path = line.split(maxsplit=5)[-1].strip()
                base = os.path.basename(path)
                if base.startswith(("libgomp", "libomp", "libiomp")) and ".so" in base:
                    names.add(path)
    except OSError:
        names = {"libgomp.so.1"}
    libs = []
    for name in sorted(names):
        try:
            # RTLD_NOLOAD: only a runtime already in the process, never load one
            libs.append(ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_LAZY))
        except (OSError, AttributeError):
            continue
    return [lib for lib in libs if hasattr(lib, "omp_set_num_threads")]


_omp_runtimes: list[ctypes.CDLL] = []


def limit_openmp() -> None:
    """Make forked children run the loaded OpenMP runtimes with one thread.

    Call after importing a library that links OpenMP (the proxqp backend does). The parent
    keeps its threads; in a child, an OpenMP parallel region would otherwise wait for the
    parent's pool threads, which ``fork`` did not copy.
    """
    found = _openmp_runtimes()
    with _CREATE:
        known = {lib._name for lib in _omp_runtimes}
        _omp_runtimes.extend(lib for lib in found if lib._name not in known)


def _after_fork_in_child() -> None:
    global _CREATE
    _CREATE = threading.Lock()  # another thread of the parent may have held it
    for lib in _omp_runtimes:
        lib.omp_set_num_threads(1)
    for obj in list(_locked):
        lock = obj.__dict__.get(_LOCK)
        if lock is None:
            continue
        if lock.acquire(blocking=False):
            lock.release()
            continue
        # held by a thread that does not exist here: the object was mid-step
        obj.__dict__[_LOCK] = threading.RLock()
        reset = getattr(obj, "reset", None)
        if callable(reset):
            reset()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
