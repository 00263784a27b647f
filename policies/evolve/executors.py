"""Where batches of offspring are evaluated: this process, a process pool, or Dask.

Every executor runs :func:`~paretochair.policies.evolve.worker.execute` on batches and
returns a handle whose ``result()`` gives the outcomes; the runner waits on the handles
in submission order, so which worker finishes first never matters. All three produce
identical outcomes for identical batches (the function is pure; workers run BLAS on one
thread).
"""

from __future__ import annotations

import concurrent.futures
import concurrent.futures.process
import multiprocessing
import os
from collections.abc import Sequence
from types import TracebackType
from typing import Any, Protocol

from ..errors import EvolutionError
from .records import Offspring, Outcome
from .worker import (
    SINGLE_THREAD_ENV,
    WorkerContext,
    execute,
    execute_in_process,
    init_process,
    limit_blas_threads,
)


class PendingBatch(Protocol):
    """A submitted batch."""

    def result(self) -> list[Outcome]:
        """Block until the outcomes are there (re-raises a worker's exception)."""
        ...

    def cancel(self) -> bool:
        """Try to cancel; True if it will never run."""
        ...


class Executor(Protocol):
    """Evaluates batches of offspring somewhere."""

    @property
    def workers(self) -> int:
        """How many batches it evaluates at once (for choosing a batch size)."""
        ...

    def submit(self, batch: Sequence[Offspring]) -> PendingBatch:
        """Start evaluating ``batch``."""
        ...

    def close(self) -> None:
        """Release the workers (idempotent)."""
        ...


class _Done:
    """An already computed batch (or its error)."""

    def __init__(self, outcomes: list[Outcome] | None, error: BaseException | None) -> None:
        self._outcomes = outcomes
        self._error = error

    def result(self) -> list[Outcome]:
        if self._error is not None:
            raise self._error
        if self._outcomes is None:  # pragma: no cover - set together with _error
            raise EvolutionError("internal error: batch has neither outcomes nor error")
        return self._outcomes

    def cancel(self) -> bool:
        return False


class InlineExecutor:
    """Evaluates each batch at once, in this process (``--workers 0``; tests, debugging)."""

    def __init__(self, context: WorkerContext) -> None:
        """Hold the context; nothing to start."""
        self._context = context
        self._closed = False

    @property
    def workers(self) -> int:
        """One (this process)."""
        return 1

    def submit(self, batch: Sequence[Offspring]) -> PendingBatch:
        """Evaluate now; errors surface on ``result()`` like for the other executors."""
        if self._closed:
            raise EvolutionError("executor is closed")
        try:
            return _Done(execute(self._context, list(batch)), None)
        except Exception as err:
            return _Done(None, err)

    def close(self) -> None:
        """Nothing to release."""
        self._closed = True

    def __enter__(self) -> InlineExecutor:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class _PoolBatch:
    """A process-pool future whose dead-worker error names what happened."""

    def __init__(self, future: concurrent.futures.Future[list[Outcome]]) -> None:
        self._future = future

    def result(self) -> list[Outcome]:
        try:
            return self._future.result()
        except concurrent.futures.process.BrokenProcessPool as err:
            raise EvolutionError(
                f"a worker process died (killed, out of memory, or a crash in the problem): {err}"
            ) from err

    def cancel(self) -> bool:
        return self._future.cancel()


class ProcessExecutor:
    """A local process pool (``spawn`` start method), one BLAS thread per worker.

    ``spawn`` gives every worker a fresh interpreter (no inherited locks, Zenoh sessions
    or numba state from the parent). The worker count defaults to the CPUs this process
    may use. While the pool is open the parent's environment carries
    :data:`~paretochair.policies.evolve.worker.SINGLE_THREAD_ENV` (restored on close):
    a spawned worker inherits its environment at start, before it loads numpy, and the
    pool starts workers lazily, so setting the variables only in the initializer would
    come too late for BLAS.
    """

    def __init__(self, context: WorkerContext, workers: int | None = None) -> None:
        """Start a pool of ``workers`` processes (None: all usable CPUs)."""
        count = workers if workers is not None else usable_cpus()
        if count < 1:
            raise EvolutionError(f"a process pool needs >= 1 worker, got {count}")
        self._count = count
        self._saved_env = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
        os.environ.update(SINGLE_THREAD_ENV)
        try:
            self._pool: concurrent.futures.ProcessPoolExecutor | None = (
                concurrent.futures.ProcessPoolExecutor(
                    max_workers=count,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=init_process,
                    initargs=(context,),
                )
            )
        except Exception:
            self._restore_env()
            raise

    @property
    def workers(self) -> int:
        """The pool size."""
        return self._count

    def submit(self, batch: Sequence[Offspring]) -> PendingBatch:
        """Queue ``batch`` on the pool."""
        if self._pool is None:
            raise EvolutionError("executor is closed")
        return _PoolBatch(self._pool.submit(execute_in_process, list(batch)))

    def close(self) -> None:
        """Cancel queued batches, wait for running ones, stop the workers (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            self._restore_env()

    def _restore_env(self) -> None:
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value

    def __enter__(self) -> ProcessExecutor:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class DaskExecutor:
    """Batches evaluated on a Dask distributed cluster (``--scheduler tcp://HOST:PORT``).

    The context (problem and local searches) is scattered to every worker once. Dask's
    nanny starts workers with OMP/MKL/OPENBLAS_NUM_THREADS=1 by default
    (``distributed.nanny.pre-spawn-environ``); each task also pins already-loaded BLAS
    libraries when threadpoolctl is installed. Workers should run one thread each
    (``--nthreads 1``): the problem is called from the worker's threads.
    """

    def __init__(self, context: WorkerContext, address: str) -> None:
        """Connect to the scheduler at ``address`` and send the context to the workers."""
        try:
            import distributed  # noqa: PLC0415 - optional dependency
        except ImportError as err:
            raise EvolutionError(
                "--scheduler needs Dask distributed: pip install 'paretochair[cluster]'"
            ) from err
        try:
            # distributed's own annotations are partial; keep the client untyped.
            client_class: Any = distributed.Client
            self._client: Any = client_class(address, set_as_default=False)
        except (OSError, TimeoutError) as err:
            raise EvolutionError(f"cannot reach the Dask scheduler at {address}: {err}") from err
        try:
            self._context = self._client.scatter(context, broadcast=True, hash=False)
            self._count = max(1, int(sum(self._client.nthreads().values())))
        except Exception:
            self._client.close()
            raise
        self._closed = False

    @property
    def workers(self) -> int:
        """Worker threads in the cluster when connected."""
        return self._count

    def submit(self, batch: Sequence[Offspring]) -> PendingBatch:
        """Submit ``batch`` as one task."""
        if self._closed:
            raise EvolutionError("executor is closed")
        future: PendingBatch = self._client.submit(
            execute_on_dask, self._context, list(batch), pure=False
        )
        return future

    def close(self) -> None:
        """Disconnect (idempotent); the cluster itself keeps running."""
        if not self._closed:
            self._closed = True
            self._client.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def execute_on_dask(context: WorkerContext, batch: Sequence[Offspring]) -> list[Outcome]:
    """Dask task: pin BLAS threads, then :func:`execute`."""
    os.environ.update(SINGLE_THREAD_ENV)
    limit_blas_threads()
    return execute(context, batch)


def usable_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def make_executor(
    context: WorkerContext, *, workers: int | None = None, scheduler: str | None = None
) -> InlineExecutor | ProcessExecutor | DaskExecutor:
    """The executor a run asked for: Dask if ``scheduler``, inline if ``workers == 0``,
    else a process pool of ``workers`` (None: all usable CPUs)."""
    if scheduler is not None:
        if workers is not None:
            raise EvolutionError("give either a worker count or a Dask scheduler, not both")
        return DaskExecutor(context, scheduler)
    if workers == 0:
        return InlineExecutor(context)
    return ProcessExecutor(context, workers)
