"""Where the runs of a sweep execute: in process, a local process pool, or a Dask cluster.

Every engine has the same ``map(fn, tasks)``: results come back in task order, one at a
time, so the caller can record each as it arrives. The objective is the same function on
every engine; only the place it runs changes.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing import get_context
from types import TracebackType
from typing import Any, Protocol, Self, TypeVar

from tools.errors import ToolError

T = TypeVar("T")
R = TypeVar("R")

ENGINE_NAMES = ("local", "dask")


class EngineError(ToolError, RuntimeError):
    """An engine could not be started."""


class Engine(Protocol):
    """Runs a function over tasks somewhere and returns the results in task order."""

    name: str
    workers: int

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        """``fn(task)`` for every task, in order."""
        ...

    def close(self) -> None:
        """Release the workers."""
        ...


class _Closing:
    """Context-manager support for engines."""

    def close(self) -> None:
        """Nothing to release."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class SerialEngine(_Closing):
    """Runs every task in this process, one after the other."""

    name = "serial"
    workers = 1

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        """``fn(task)`` for every task, in order."""
        for task in tasks:
            yield fn(task)


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the parent's to handle (it keeps the checkpoint)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _cancel(futures: Sequence[Future[Any]]) -> None:
    for future in futures:
        future.cancel()


class LocalEngine(_Closing):
    """A pool of worker processes on this machine (spawned, so no state is inherited)."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1
        if self.workers < 1:
            raise EngineError(f"workers must be >= 1, got {self.workers}")
        self._pool: ProcessPoolExecutor | None = None

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=get_context("spawn"),
                                             initializer=_ignore_sigint)
        return self._pool

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        """``fn(task)`` for every task on the pool, in order."""
        pool = self._executor()
        futures = [pool.submit(fn, task) for task in tasks]
        try:
            for future in futures:
                yield future.result()
        finally:
            _cancel(futures)

    def close(self) -> None:
        """Stop the workers (running tasks finish, queued ones are dropped)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskEngine(_Closing):
    """A Dask ``distributed`` cluster: a scheduler address, a given client, or a local one.

    Args:
        address: scheduler address (``tcp://host:8786``); None starts a ``LocalCluster``.
        workers: worker count of the local cluster (one thread each: a lockstep run is
            single-threaded and its channels are per process).
        processes: local cluster of processes (True) or of threads in this process.
        client: an existing ``distributed.Client`` to use (not closed by :meth:`close`).
    """

    name = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None,
                 processes: bool = True, client: Any = None) -> None:
        try:
            import distributed
        except ImportError as exc:
            raise EngineError("the dask engine needs the 'distributed' extra: "
                              "pip install 'broach[distributed]'") from exc
        self._cluster: Any = None
        self._own_client = client is None
        if client is not None:
            self._client = client
        elif address is not None:
            self._client = distributed.Client(address)  # type: ignore[no-untyped-call]
        else:
            self._cluster = distributed.LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                processes=processes, dashboard_address=None)
            self._client = distributed.Client(self._cluster)  # type: ignore[no-untyped-call]
        self.workers = max(sum(self._client.nthreads().values()), 1)

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        """``fn(task)`` for every task on the cluster, in order."""
        futures = self._client.map(fn, list(tasks), pure=False)
        try:
            for future in futures:
                yield future.result()
        finally:
            self._client.cancel(futures)

    def close(self) -> None:
        """Close the client and the local cluster this engine started."""
        if self._own_client:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def make_engine(name: str, workers: int | None = None, address: str | None = None) -> Engine:
    """The engine called ``name``: ``local`` (serial when ``workers`` is 1) or ``dask``."""
    if name == "local":
        if workers == 1:
            return SerialEngine()
        return LocalEngine(workers)
    if name == "dask":
        return DaskEngine(address=address, workers=workers)
    raise EngineError(f"engine must be one of {', '.join(ENGINE_NAMES)}, got {name!r}")
