"""Running independent tasks in parallel: local processes (``--workers N``) or a Dask
distributed cluster (``--scheduler ADDRESS``, the ``distributed`` extra). No scheduler of our own.

Every task is a pure function of its arguments (each carries its own seed) and runs with BLAS
on one thread, wherever it runs: float32 matrix products round differently with 1 and 2 BLAS
threads, so this is what makes a parallel run equal the sequential one, bit for bit. N workers
use N cores.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from yoho.errors import InputError


def one_thread(fn: Callable, *args) -> Any:
    """fn(*args) with BLAS limited to one thread (see the module docstring)."""
    with threadpool_limits(1):
        return fn(*args)


class Runner:
    """Maps a function over task arguments, in order, sequentially or in parallel."""

    def __init__(self, workers: int = 1, scheduler: str | None = None):
        self.workers, self.scheduler = max(1, int(workers)), scheduler
        self._pool = self._client = None

    def __enter__(self) -> "Runner":
        if self.scheduler:
            try:
                from distributed import Client
            except ImportError as exc:
                raise InputError(f"--scheduler needs Dask: pip install 'yoho[distributed]' ({exc})") from exc
            try:
                self._client = Client(self.scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise InputError(f"cannot reach the Dask scheduler at {self.scheduler}: {exc}") from exc
        elif self.workers > 1:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown()
        if self._client is not None:
            self._client.close()

    @property
    def parallel(self) -> bool:
        return self._pool is not None or self._client is not None

    def share(self, value: Any) -> Any:
        """A handle to pass large data to many tasks: on Dask it is sent to the cluster once."""
        if self._client is not None:  # a list of one: a dict would be scattered key by key
            return self._client.scatter([value], broadcast=False)[0]
        return value

    def map(self, fn: Callable, args: Sequence[tuple]) -> list:
        """[fn(*a) for a in args], run where this runner runs things; results in order."""
        return list(self.imap(fn, args))

    def imap(self, fn: Callable, args: Sequence[tuple]) -> Iterator:
        """fn(*a) for a in args, in order, each yielded as soon as it and those before it are
        done (all are submitted at once), so a long run can report progress."""
        if self._client is not None:
            futures = [self._client.submit(one_thread, fn, *a, pure=False) for a in args]
            return (f.result() for f in futures)
        if self._pool is not None:
            return self._pool.map(_star, [(fn, a) for a in args])
        return (one_thread(fn, *a) for a in args)


def _star(job: tuple) -> Any:
    fn, a = job
    return one_thread(fn, *a)


@contextmanager
def runner(workers: int = 1, scheduler: str | None = None) -> Iterator[Runner]:
    with Runner(workers, scheduler) as r:
        yield r


SPILLED = ("f0", "fl", "second_f0", "second_fl")
"""The per-keypoint group features (most of a feature set's memory, ~77 MB a scan), a second
network's too (:class:`yoho.pipeline.YohoExtractor` ``second``)."""


def spill_arrays(features: dict, stem: Path, by_path: bool = False) -> dict:
    """The features with the group features (:data:`SPILLED`) moved to ``stem.<key>.npy`` and
    memory-mapped: a pair reads only its correspondences' rows, so many scans stay within a few
    GB. With ``by_path`` they are referenced by file name (a cheap handle for another process on
    this machine; :func:`open_spilled` maps them there)."""
    out = dict(features)
    for key in SPILLED:
        if key in features:
            path = stem.with_suffix(f".{key}.npy")
            np.save(path, features[key])
            out[key] = str(path) if by_path else np.load(path, mmap_mode="r")
    return out


def open_spilled(features: dict) -> dict:
    """Memory-map the arrays a handle names by path."""
    return {k: np.load(v, mmap_mode="r") if isinstance(v, str) else v for k, v in features.items()}


def load_spilled(features: dict) -> dict:
    """The features with every array in memory (to ship to a Dask cluster)."""
    return {k: np.load(v) if isinstance(v, str) else np.asarray(v) for k, v in features.items()}
