"""Worker processes that perceive a frame's objects side by side.

Each object of a frame goes through depth refinement, generation and registration on its own
(:func:`app.perceive.perceive_detection`): independent, seeded, pure numpy/Open3D work holding the
GIL, so threads gain nothing and processes gain nearly the number of cores (10 objects of a frame
on 2 cores: 2.42 s -> 1.33 s, the same meshes bit for bit). :class:`Workers` is a process pool
made for it:

- started from a ``forkserver`` (a clean process that imported :mod:`app.perceive` once, never
  ran OpenMP or a simulator): forking the runner itself, with PyBullet connected and OpenMP's
  threads started, is unsafe;
- started ahead (:meth:`Workers.start`), while the runner builds its world; until every worker
  has started (the forkserver imports the runner's modules, seconds on a busy 2-core machine) maps
  run in the caller's process rather than wait (:attr:`Workers.ready`);
- workers ignore Ctrl-C: the runner alone stops the run, writes its record and shuts them down;
- where a worker dies or the work cannot be pickled, that map is done again in the runner's
  process and the rest of the run goes without workers (:attr:`Workers.broken` says why): a result
  is never lost to the pool. An error of the work itself is raised as it would be in this process.

``Workers(1)`` (or 0 on a one-core machine) maps in the caller's process.
"""
from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import wait as futures_wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterable

__all__ = ["Workers", "default_workers", "MAX_WORKERS"]

MAX_WORKERS = 4  # processes at most when the count is left to the machine (0)


def default_workers() -> int:
    """One worker per CPU core this process may use, at most :data:`MAX_WORKERS`."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(MAX_WORKERS, cores))


def _ignore_interrupt() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _ready() -> int:
    return os.getpid()


class Workers:
    """A pool of ``n`` perception worker processes (0: :func:`default_workers`; 1: none, maps run in
    this process). Use as a context manager, or call :meth:`close`."""

    def __init__(self, n: int = 0, preload: tuple[str, ...] = ("app.perceive",)):
        if n < 0:
            raise ValueError(f"workers must be >= 0 (0: one per core), got {n}")
        self.n = default_workers() if n == 0 else int(n)
        self.preload = preload
        self.broken: str | None = None  # why the pool was given up, if it was
        self._pool: ProcessPoolExecutor | None = None
        self._warming: list = []  # the workers' first (empty) tasks: done once they have started

    @property
    def parallel(self) -> bool:
        """Whether maps run in worker processes (more than one worker, the pool not given up)."""
        return self.n > 1 and self.broken is None

    @property
    def ready(self) -> bool:
        """Whether every worker has started (imported what it needs); until then maps run here."""
        return self._pool is not None and all(f.done() for f in self._warming)

    def wait(self, timeout_s: float = 60.0) -> bool:
        """Start the workers and wait until they are :attr:`ready` (at most ``timeout_s``); whether
        they are."""
        self.start()
        if self._pool is None:
            return False
        futures_wait(self._warming, timeout=timeout_s)
        return self.ready

    def start(self) -> "Workers":
        """Start the processes now (and let them import) rather than at the first map."""
        if self.parallel and self._pool is None:
            try:
                ctx = multiprocessing.get_context("forkserver")
                ctx.set_forkserver_preload(list(self.preload))
                self._pool = ProcessPoolExecutor(self.n, mp_context=ctx, initializer=_ignore_interrupt)
                # each worker's start is asked for; nobody waits for it (see map)
                self._warming = [self._pool.submit(_ready) for _ in range(self.n)]
            except (OSError, ValueError, RuntimeError) as e:
                self._give_up(f"workers could not start: {type(e).__name__}: {e}")
        return self

    def map(self, fn: Callable, items: Iterable) -> list:
        """``[fn(x) for x in items]``, in the workers when there are two items or more; ``fn`` and the
        items must pickle (a module-level function and plain data)."""
        items = list(items)
        if len(items) < 2 or not self.parallel:
            return [fn(x) for x in items]
        self.start()
        if not self.ready:  # still importing: waiting for them would cost more than they save
            return [fn(x) for x in items]
        try:
            pickle.dumps(fn)
        except Exception as e:  # a lambda, a closure: it cannot travel
            self._give_up(f"the work cannot go to a worker: {type(e).__name__}: {e}")
        if self._pool is None:
            return [fn(x) for x in items]
        futures = [self._pool.submit(fn, x) for x in items]
        try:
            return [f.result() for f in futures]
        except KeyboardInterrupt:
            for f in futures:
                f.cancel()
            raise
        except BrokenProcessPool as e:  # a worker died: done here, and the run goes on without
            self._give_up(f"worker failed: {type(e).__name__}: {e}")
            return [fn(x) for x in items]
        # any other error is fn's own (or an item's that would not pickle), raised as it would be here

    def _give_up(self, reason: str) -> None:
        self.broken = reason
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "Workers":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
