"""Where the builder's tasks run: this process, a local process pool, or a Dask cluster.

:func:`open_executor` gives one :class:`concurrent.futures.Executor` for all three, so a
caller submits the same tasks (one per scene, chunk or variant) whatever runs them:

- ``scheduler=None``: with ``workers=1`` the tasks run in this process as they are
  submitted; otherwise in ``workers`` spawned processes of the standard library's pool. Those
  ignore Ctrl-C (this process handles it: the tasks not yet started are cancelled and the
  ones running finish, so there are neither worker tracebacks nor a hung pool) and end when
  this process dies, even by SIGKILL. A worker that dies (killed, out of memory) breaks the
  pool: the caller's ``result()`` raises :class:`BrokenProcessPool` and nothing is retried
  here; callers whose tasks keep their finished work resume on the next run.
- ``scheduler="local"``: a ``dask.distributed.LocalCluster`` on this machine with
  ``workers`` single-threaded worker processes, which ignore Ctrl-C (so does this process
  for the second they take to start) and end when this process dies.
- ``scheduler=ADDRESS`` (``tcp://host:8786``): the Dask cluster there; ``workers`` is not
  used, the cluster has its own. The address is first asked who it is, within
  :data:`CONNECT_TIMEOUT_S` seconds (``$PEDBENCH_SCHEDULER_TIMEOUT_S``), so a closed port,
  an unroutable address or a service that is not a Dask scheduler is one sentence, never a
  hang.

On Dask, Ctrl-C or an error cancels the tasks not finished and closes the client (and a
local cluster with its running tasks); a task whose worker dies is run again elsewhere, up
to the scheduler's ``distributed.scheduler.allowed-failures`` times (3 by default), so
callers' tasks must be safe to run twice: write their results atomically. Dask is an
optional extra (``pip install 'pedbench[dask]'``); it is imported only when a scheduler is
named.
"""

from __future__ import annotations

import asyncio
import ctypes
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from multiprocessing import get_context
from typing import Any

from benchmark.errors import SchedulerError

__all__ = ["LOCAL", "check_scheduler", "check_workers", "open_executor", "slots", "worker_count",
           "worker_death"]

#: The ``scheduler`` value that starts a Dask cluster on this machine.
LOCAL = "local"
#: Seconds to wait for a Dask scheduler named by address (:func:`connect_timeout_s`).
CONNECT_TIMEOUT_S = 10
#: The environment variable that sets another wait, in seconds.
TIMEOUT_ENV = "PEDBENCH_SCHEDULER_TIMEOUT_S"


@contextmanager
def open_executor(scheduler: str | None, workers: int, *,
                  initializer: Callable[[], Any] | None = None,
                  interrupted: str = "letting the running tasks finish") -> Iterator[Executor]:
    """An executor for ``workers`` tasks at a time on ``scheduler`` (see the module).

    Args:
        scheduler: None (this machine's process pool), ``"local"`` (a Dask ``LocalCluster``)
            or the address of a Dask scheduler.
        workers: processes to start (None and ``"local"``); at least 1.
        initializer: run once in each worker process before its first task (never in this
            process), e.g. to limit a library's threads.
        interrupted: what the message on Ctrl-C says happens next (process pool only).

    Raises:
        SchedulerError: ``workers`` is not a positive integer, Dask is not installed, or
            the scheduler cannot be reached.
    """
    check_workers(workers)
    if scheduler is None:
        if workers == 1:
            yield _InThisProcess()
        else:
            with _process_pool(workers, initializer, interrupted) as pool:
                yield pool
        return
    with _dask_client(scheduler, workers) as client:
        executor = _DaskExecutor(client, initializer)
        try:
            yield executor
        except BaseException:
            executor.shutdown(wait=False)  # cancels what has not finished
            raise
        executor.shutdown(wait=True)


def check_scheduler(scheduler: str | None) -> None:
    """Refuse, before any work, a ``scheduler`` that :func:`open_executor` would refuse:
    Dask not installed, a value that is not an address, or an address where no Dask
    scheduler answers within :func:`connect_timeout_s` seconds. None and ``"local"`` need
    only Dask (a ``LocalCluster`` is started when the executor opens)."""
    if scheduler is None:
        return
    distributed = _distributed()
    _check_address(scheduler)
    if scheduler != LOCAL:
        _check_scheduler(distributed, scheduler, connect_timeout_s())


def check_workers(workers: object) -> None:
    """Refuse a ``workers`` that is not a positive integer."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SchedulerError(f"workers must be an integer >= 1, got {workers!r}")


def _cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def worker_count(requested: int, tasks: int | None) -> int:
    """The processes to start for ``tasks`` tasks (None: not known): at most one per core and
    one per task (more would only cost memory)."""
    return max(1, min(requested, _cores(), requested if tasks is None else max(tasks, 1)))


def slots(executor: Executor) -> int:
    """How many tasks ``executor`` runs at once (for a Dask cluster: its threads now), so a
    caller can keep that many, and a few more, submitted."""
    count = getattr(executor, "slots", None)
    return max(1, count()) if callable(count) else 1


def worker_death(exc: BaseException) -> str | None:
    """What ``exc``, raised by a future's ``result()``, says about a worker process that
    died running the task; None when it is the task's own error."""
    if isinstance(exc, BrokenProcessPool):
        return "killed, or out of memory; the process pool does not retry"
    distributed = sys.modules.get("distributed")
    if distributed is not None and isinstance(exc, distributed.KilledWorker):
        return ("its workers died on every try the scheduler's "
                "distributed.scheduler.allowed-failures permits")
    return None


# --- this process -----------------------------------------------------------------------------


class _InThisProcess(Executor):
    """Runs each task when it is submitted; its outcome is in the returned future. Ctrl-C and
    other non-``Exception`` errors are not caught, so they stop the caller at once."""

    def slots(self) -> int:
        return 1

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # the caller gets it from the future, as from a pool
            future.set_exception(exc)
        return future


# --- the standard library's process pool ------------------------------------------------------


class _ProcessPool(ProcessPoolExecutor):
    """A spawn pool whose submissions ignore Ctrl-C meanwhile, so that a worker a submission
    starts inherits the ignored signal from its first instruction (not only once its
    initializer runs)."""

    def slots(self) -> int:
        return self._max_workers

    def submit(self, fn, /, *args, **kwargs) -> Future:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) \
            if threading.current_thread() is threading.main_thread() else None
        try:
            return super().submit(fn, *args, **kwargs)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)


@contextmanager
def _process_pool(workers: int, initializer: Callable[[], Any] | None,
                  interrupted: str) -> Iterator[ProcessPoolExecutor]:
    """``workers`` processes, started now so that they import while the caller prepares its
    tasks. On an error or Ctrl-C the tasks not yet started are cancelled and the running ones
    finish, so the pool always shuts down."""
    pool = _ProcessPool(workers, mp_context=get_context("spawn"), initializer=_init_worker,
                        initargs=(os.getpid(), initializer))
    try:
        for _ in range(workers):
            pool.submit(int)  # each submission starts one more process until there are enough
        yield pool
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):
            print(f"pedbench: interrupted; {interrupted}", file=sys.stderr)
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _init_worker(parent: int, initializer: Callable[[], Any] | None) -> None:
    # Ctrl-C reaches every process of the terminal's group; only the parent acts on it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _end_with(parent)
    if initializer is not None:
        initializer()


_PR_SET_PDEATHSIG = 1


def _end_with(parent: int) -> None:
    """End this worker when the process ``parent`` dies, even by SIGKILL: at once on Linux
    (the kernel's parent-death signal), within a second elsewhere (a watching thread)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass
    threading.Thread(target=_watch_parent, args=(parent,), name="pedbench-parent-watch",
                     daemon=True).start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:  # once the parent is gone, another process adopts this one
        time.sleep(1.0)
    os._exit(1)


# --- Dask -------------------------------------------------------------------------------------


def _distributed():
    try:
        import distributed
    except ImportError:
        raise SchedulerError("--scheduler needs Dask, which is not installed; install "
                             "pedbench[dask] (pip install 'pedbench[dask]')") from None
    return distributed


@contextmanager
def _dask_client(scheduler: str, workers: int) -> Iterator[Any]:
    """A client of the cluster at ``scheduler``, or of a new ``LocalCluster``; both closed on
    exit."""
    distributed = _distributed()
    _check_address(scheduler)
    if scheduler == LOCAL:
        # Ctrl-C is this process's to handle: the cluster's processes inherit it ignored (so
        # it is ignored here too for the second or so that they take to start).
        blocked = _hold_sigint()
        try:
            with _dask_config(_LOCAL_CONFIG):
                cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                                   processes=True, dashboard_address=None,
                                                   # no fixed port for its HTTP endpoints
                                                   scheduler_kwargs={"dashboard_address": ":0"})
        except BaseException:
            _release_sigint(blocked)
            raise
        try:
            _release_sigint(blocked)
            with distributed.Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    timeout_s = connect_timeout_s()
    _check_scheduler(distributed, scheduler, timeout_s)
    try:
        client = distributed.Client(scheduler, timeout=timeout_s)
    except (OSError, ValueError, TypeError) as exc:
        raise SchedulerError(f"cannot reach the Dask scheduler at --scheduler {scheduler} "
                             f"({exc}); start one (dask scheduler) or check the address") from None
    with client:
        yield client


def _check_address(scheduler: object) -> None:
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise SchedulerError(f"--scheduler must be 'local' or a Dask scheduler address such "
                             f"as tcp://host:8786, got {scheduler!r}")


def connect_timeout_s() -> float:
    """Seconds to wait for a Dask scheduler named by address: ``$PEDBENCH_SCHEDULER_TIMEOUT_S``
    when set to a positive number, else :data:`CONNECT_TIMEOUT_S`."""
    try:
        value = float(os.environ.get(TIMEOUT_ENV, CONNECT_TIMEOUT_S))
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise SchedulerError(f"{TIMEOUT_ENV} must be a positive number of seconds, got "
                             f"{os.environ.get(TIMEOUT_ENV)!r}")
    return value


def _check_scheduler(distributed: Any, address: str, timeout_s: float) -> None:
    """Ask ``address`` who it is, within ``timeout_s`` seconds, and refuse it unless a Dask
    scheduler answers. Dask's own client waits without bound for a service that accepts
    the connection but never answers (an HTTP server), and reads the reply of one that
    does answer as a frame length (a MemoryError), so it is sent only to a scheduler."""
    from distributed.core import rpc

    args = distributed.Security().get_connection_args("client")

    async def identity() -> Any:
        async with rpc(address, timeout=timeout_s, connection_args=args) as scheduler:
            return await scheduler.identity()

    try:
        reply = asyncio.run(asyncio.wait_for(identity(), timeout_s))
    except TimeoutError:
        raise SchedulerError(f"no Dask scheduler answered at --scheduler {address} within "
                             f"{timeout_s:g} s; start one (dask scheduler), check the address "
                             f"and port, or raise {TIMEOUT_ENV}") from None
    except OSError as exc:  # refused, unroutable: Dask retries until its timeout
        raise SchedulerError(f"cannot reach the Dask scheduler at --scheduler {address} "
                             f"({exc}); start one (dask scheduler) or check the address") from None
    except Exception as exc:  # whatever a service that is not Dask makes the reader raise
        raise SchedulerError(f"--scheduler {address} did not answer as a Dask scheduler "
                             f"({type(exc).__name__}: {str(exc)[:120]}); check the address "
                             "and port of the scheduler (dask scheduler prints them)") from None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        kind = reply.get("type") if isinstance(reply, dict) else type(reply).__name__
        raise SchedulerError(f"--scheduler {address} is a Dask {kind}, not a scheduler; give "
                             "the scheduler's address (dask scheduler prints it)")


#: Dask starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which turns off glibc's
#: adaptive mmap threshold: every decoded camera image (0.7 MB at 640 x 360) is then mapped
#: and unmapped afresh, about twice the system time per image (``perf/bench_scaleout.py``).
#: A build's workers allocate the same sizes over and over, which the adaptive threshold
#: serves from the heap.
_LOCAL_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


def _dask_config(options: dict[str, Any]):
    import dask

    return dask.config.set(options)


def _hold_sigint() -> Any:
    """Ignore SIGINT in this process (the main thread only; None elsewhere), so that the
    processes started meanwhile inherit it ignored; returns the handler to restore. (A
    pending signal cannot be kept instead: native threads, e.g. the BLAS library's, would
    take it and drop it.)"""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGINT, signal.SIG_IGN)


def _release_sigint(handler: Any) -> None:
    if handler is not None:
        signal.signal(signal.SIGINT, handler)


class _DaskExecutor(Executor):
    """``Client.get_executor()`` whose tasks first run ``initializer`` once per worker
    process. Tasks are impure (never merged by their arguments' hash: they write files)."""

    def __init__(self, client: Any, initializer: Callable[[], Any] | None) -> None:
        self._inner = client.get_executor(pure=False)
        self._initializer = initializer
        self._client = client

    def slots(self) -> int:
        return sum(self._client.nthreads().values())

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if self._initializer is None:
            return self._inner.submit(fn, *args, **kwargs)
        return self._inner.submit(_initialized, self._initializer, fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._inner.shutdown(wait=wait and not cancel_futures)


_INITIALIZED: set[Callable[[], Any]] = set()


def _initialized(initializer: Callable[[], Any], fn: Callable[..., Any], /, *args: Any,
                 **kwargs: Any) -> Any:
    """Run ``initializer`` once in this (worker) process, then ``fn``."""
    if initializer not in _INITIALIZED:
        initializer()
        _INITIALIZED.add(initializer)
    return fn(*args, **kwargs)
