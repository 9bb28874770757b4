"""Where the chunks of a study run: local processes, or a Dask cluster. One tiny interface.

An :class:`Executor` is a context manager with one method, ``results(fn, items, split)``:
it runs ``fn(item)`` for every item, wherever it likes, and yields ``(index, result)`` as
each finishes, or ``(index, exception)`` for an item it gave up on. It never changes what
``fn`` computes, so every executor gives the same rows (the runs carry their own seeds).

A worker process that dies (killed, out of memory) loses only the items it was running:
they are run again, ``split(item)`` into single runs, so that one run that kills its
worker every time is given up alone (after :data:`ATTEMPTS` tries) and the others are stored.

To add an executor: subclass :class:`Executor`, set ``name``, implement ``results`` (and
``__enter__``/``__exit__`` if it holds resources), and add it to :data:`EXECUTORS`.
"""
from __future__ import annotations

import os
from abc import ABC, abstractmethod

__all__ = ["Executor", "LocalExecutor", "DaskExecutor", "EXECUTORS", "get_executor", "ExecutorError", "ATTEMPTS",
           "max_local_workers", "check_scheduler_address"]

#: How many times an item is tried on workers that die before it is given up.
ATTEMPTS = 3


class ExecutorError(ValueError):
    """An executor that cannot start (a scheduler that does not answer, dask not installed)."""


class WorkerLost(RuntimeError):
    """The worker process running an item died every time it was tried."""


class Executor(ABC):
    """Runs items (chunks of runs) and yields their results as they complete."""

    name = "executor"
    workers = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @abstractmethod
    def results(self, fn, items, split=None):
        """Yield ``(index, fn(items[index]))`` as they finish (any order); ``(index, exception)`` when given up.

        ``split(item) -> list of items`` (optional) breaks an item into smaller ones after its worker died;
        their results are yielded under the same index, one after the other.
        """

    def describe(self) -> str:
        return f"{self.name} ({self.workers} worker{'s' * (self.workers != 1)})"

    def limit(self, n_items: int):
        """Start no more workers than ``n_items`` (called before ``__enter__``); a cluster of its own ignores it."""


class _Retrier:
    """Bookkeeping shared by the executors: attempts per item, splitting after a lost worker."""

    def __init__(self, items, split):
        self.pending = {i: (i, it, 0) for i, it in enumerate(items)}   # id -> (index, item, attempts)
        self.split = split
        self._next = len(items)

    def lost(self, ident, err):
        """An item whose worker died: the items to submit again, or the (index, error) to give up with."""
        index, item, n = self.pending.pop(ident)
        n += 1
        if n >= ATTEMPTS:
            lost = WorkerLost(f"the worker process running it died {n} times ({err}); e.g. killed by the operating "
                              "system for lack of memory")
            lost.item = item
            return [], (index, lost)
        parts = self.split(item) if (self.split is not None and n >= 1) else [item]
        if len(parts) <= 1:
            parts = [item]
        again = []
        for p in parts:
            self.pending[self._next] = (index, p, n)
            again.append(self._next)
            self._next += 1
        return again, None


def max_local_workers() -> int:
    """The most worker processes an executor starts on this machine: 4 per core (more only wait for a core)."""
    return 4 * (os.cpu_count() or 1)


def _check_workers(workers, what="workers"):
    if workers is None:
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"{what}={workers!r} must be a whole number >= 1")
    limit = max_local_workers()
    if workers > limit:
        raise ValueError(f"{what}={workers}: more worker processes than this machine can run usefully (at most "
                         f"{limit}: 4 per core, {os.cpu_count() or 1} cores); give {what} <= {limit} (default: one "
                         "per core)")


def _stop_pool(ex, clean: bool):
    """Shut a process pool down: wait for it after a clean end, else end its workers now (none left behind)."""
    if clean:
        ex.shutdown(wait=True, cancel_futures=True)
        return
    procs = list((getattr(ex, "_processes", None) or {}).values())
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except (OSError, ValueError, AttributeError):
            pass
    for p in procs:
        try:
            p.join(5)
            if p.is_alive():
                p.kill()
                p.join(5)
        except (OSError, ValueError, AttributeError, AssertionError):
            pass
    # the pool's manager thread sees its workers gone and ends: wait for it here, or the interpreter's exit
    # (SIGTERM: right after this) wakes it through a pipe already closed and prints a traceback
    manager = getattr(ex, "_executor_manager_thread", None)
    if manager is not None:
        manager.join(10)


class LocalExecutor(Executor):
    """Processes on this machine (``workers``, default all cores, at most :func:`max_local_workers`).

    Every run runs in a worker process, never in the caller's (``workers = 1``: a pool of one), so that a
    run that ends its process (``os._exit``, a crash, the out-of-memory killer) is a row and the study goes
    on. A pool never starts more workers than it has items. When the caller stops early (an exception,
    Ctrl-C, SIGTERM in ``nqcs sweep``), the workers are ended at once: none is left behind.
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        _check_workers(workers)
        self.workers = workers or os.cpu_count() or 1

    def limit(self, n_items: int):
        self.workers = max(1, min(self.workers, n_items))

    def results(self, fn, items, split=None):
        if not items:
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        # fork: the workers start with the models the parent compiled (and need no import of their own)
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
        lost = []
        ex = ProcessPoolExecutor(max_workers=max(1, min(self.workers, len(items))), mp_context=ctx)
        clean = False
        try:
            futs = {ex.submit(fn, it): (i, it) for i, it in enumerate(items)}
            for f in as_completed(futs):
                i, it = futs[f]
                try:
                    res = f.result()
                except BrokenProcessPool:      # a worker died: every unfinished item of the pool is lost with it
                    lost.append((i, it))
                    continue
                yield i, res
            clean = True
        finally:
            _stop_pool(ex, clean)
        # the lost items again, a run at a time in a pool of one worker: a run that kills its worker is found
        # and given up alone after ATTEMPTS tries; the others are stored as if nothing had happened
        ex = None
        clean = False
        try:
            for i, it in sorted(lost, key=lambda x: x[0]):
                for part in (split(it) if split is not None else [it]):
                    for attempt in range(1, ATTEMPTS + 1):
                        if ex is None:
                            ex = ProcessPoolExecutor(max_workers=1, mp_context=ctx)
                        try:
                            res = ex.submit(fn, part).result()
                        except BrokenProcessPool:
                            ex.shutdown(wait=True)
                            ex = None
                            continue
                        yield i, res
                        break
                    else:
                        err = WorkerLost(f"the worker process running it died {ATTEMPTS} times (it ended abruptly: "
                                         "killed, e.g. by the operating system for lack of memory, or exited)")
                        err.item = part
                        yield i, err
            clean = True
        finally:
            if ex is not None:
                _stop_pool(ex, clean)


class DaskExecutor(Executor):
    """``dask.distributed``: a ``LocalCluster`` of ``workers`` processes, or the cluster at ``scheduler``.

    Each worker is one process with one thread; nqcs must be importable there. A worker that dies
    is replaced by its nanny and Dask runs its tasks again; an item lost :data:`ATTEMPTS` times is
    split and tried again, then given up.
    """

    name = "dask"

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *, connect_timeout: float = 10.0):
        _check_workers(workers)
        if scheduler is not None and workers is not None:
            raise ValueError("give workers (a LocalCluster) or scheduler (an existing cluster), not both")
        if scheduler is not None:
            check_scheduler_address(scheduler)
        self.scheduler = scheduler
        self.workers = workers or (None if scheduler else os.cpu_count() or 1)
        self.connect_timeout = connect_timeout
        self.client = None
        self.cluster = None

    def __enter__(self):
        try:
            import logging

            from distributed import Client, LocalCluster
        except ImportError as err:
            raise ExecutorError(f"the dask executor needs dask.distributed: pip install 'nqcs[dask]' ({err})") from None
        try:
            if self.scheduler is None:
                import dask

                # a worker's statistical profiler samples its threads every 10 ms: about a fifth of the CPU of
                # a run of this size; the cluster is ours, so it is switched off (a --scheduler cluster keeps its own)
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                dashboard_address=None, silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
            else:
                self.client = Client(self.scheduler, timeout=self.connect_timeout)
                self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        except (OSError, TimeoutError) as err:
            self.__exit__(None, None, None)
            raise ExecutorError(f"--scheduler {self.scheduler}: cannot connect to a Dask scheduler there "
                                f"({type(err).__name__}: {err})") from None
        return self

    def __exit__(self, *exc):
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing a cluster that is already gone
                    pass
        self.client = self.cluster = None
        return False

    def limit(self, n_items: int):
        if self.scheduler is None and self.cluster is None:
            self.workers = max(1, min(self.workers, n_items))

    def describe(self) -> str:
        where = self.scheduler or "LocalCluster"
        return f"dask ({where}, {self.workers} worker{'s' * (self.workers != 1)})"

    def results(self, fn, items, split=None):
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        book = _Retrier(items, split)
        client = self.client

        def submit(ident):
            _, it, _ = book.pending[ident]
            f = client.submit(fn, it, pure=False)
            futs[f.key] = ident
            return f

        futs = {}
        ac = as_completed([submit(i) for i in list(book.pending)])
        for f in ac:
            ident = futs.pop(f.key)
            if f.status == "finished":
                res = f.result()
                yield book.pending.pop(ident)[0], res
                continue
            err = f.exception()
            if isinstance(err, KilledWorker) or f.status == "lost":
                again, give_up = book.lost(ident, f"{type(err).__name__}: {err}")
                if give_up:
                    yield give_up
                for a in again:
                    ac.add(submit(a))
            else:                                   # fn itself raised (it should not: runs catch their errors)
                yield book.pending.pop(ident)[0], err


_PROTOCOLS = ("tcp", "tls", "ucx", "ws", "wss")


def check_scheduler_address(address) -> str:
    """``address`` if it is a Dask scheduler address (``tcp://host:port``, ``host:port``; tls, ucx, ws, wss too);
    else ValueError saying what is expected. Nothing is contacted."""
    import re

    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"scheduler={address!r}: not a Dask scheduler address; expected tcp://host:port "
                         "(e.g. tcp://10.0.0.5:8786)")
    m = re.fullmatch(r"(?:([A-Za-z][A-Za-z0-9+.-]*)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+)(?::(\d+))?/?", address)
    why = None
    if m is None:
        why = "it is not of the form tcp://host:port"
    elif m.group(1) is not None and m.group(1).lower() not in _PROTOCOLS:
        why = f"the protocol {m.group(1)!r} is not one of {', '.join(_PROTOCOLS)}"
    elif m.group(3) is None:
        why = "it has no port (a scheduler listens on tcp://host:8786 by default)"
    elif not 1 <= int(m.group(3)) <= 65535:
        why = f"the port {m.group(3)} is not in 1..65535"
    if why:
        raise ValueError(f"scheduler={address!r}: not a Dask scheduler address: {why}; expected tcp://host:port "
                         "(e.g. tcp://10.0.0.5:8786)")
    return address


EXECUTORS = {"local": LocalExecutor, "dask": DaskExecutor}


def get_executor(executor, workers=None, scheduler=None) -> Executor:
    """An executor by name (``"local"``, ``"dask"``) or the instance given."""
    if isinstance(executor, Executor):
        if workers is not None or scheduler is not None:
            raise ValueError("workers and scheduler belong to the executor instance given; do not pass them too")
        return executor
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; valid: {list(EXECUTORS)}")
    if executor == "local":
        if scheduler is not None:
            raise ValueError("scheduler is for the dask executor (executor='dask')")
        return LocalExecutor(workers)
    return DaskExecutor(workers, scheduler)
