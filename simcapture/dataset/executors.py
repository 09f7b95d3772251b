"""Executors: run :func:`simcapture.dataset.worker.run_sample` over tasks and yield results as they finish.

- ``serial``: in the driver process (``workers = 1``).
- ``pool``: a local :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` start method, so no
  worker inherits a half-initialised renderer). Each worker process keeps its renderer loaded.
- ``ray``: one Ray task per sample on the cluster at ``address`` (or a local Ray), with retries of
  lost work, inputs shipped to the nodes and outputs streamed back: :mod:`simcapture.dataset.ray_executor`.

All three keep a bounded number of tasks in flight (2 per worker), so stopping on a fatal error
leaves little work to throw away. The results' order differs between executors; their content does not.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent import futures
from typing import Iterable, Iterator

from .worker import init_worker, run_sample

__all__ = ["EXECUTORS", "WorkerCrashed", "check_run_options", "default_workers", "run_serial", "run_pool",
           "run_tasks"]

EXECUTORS = ("pool", "ray")


class WorkerCrashed(RuntimeError):
    """A worker process died (e.g. killed or out of memory); the job stops and a rerun resumes."""


def default_workers() -> int:
    """Workers = usable CPU cores."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_serial(tasks: Iterable[dict], threads: int | None = None) -> Iterator[dict]:
    init_worker(threads)
    for task in tasks:
        yield run_sample(task)


def run_pool(tasks: Iterable[dict], workers: int, threads: int | None = None) -> Iterator[dict]:
    threads = threads or max(1, default_workers() // workers)
    ctx = multiprocessing.get_context("spawn")
    pool = futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker,
                                       initargs=(threads, os.getpid()))
    it = iter(tasks)
    pending: set[futures.Future] = set()
    try:
        for task in it:
            pending.add(pool.submit(run_sample, task))
            if len(pending) >= 2 * workers:
                break
        while pending:
            done, pending = futures.wait(pending, return_when=futures.FIRST_COMPLETED)
            for fut in done:
                try:
                    result = fut.result()
                except futures.process.BrokenProcessPool as exc:
                    raise WorkerCrashed(f"a worker process died ({exc}); rerun the job to resume") from None
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(pool.submit(run_sample, nxt))
                yield result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def check_run_options(executor: str = "pool", workers: int | None = None, threads: int | None = None) -> None:
    """Raise ``ValueError`` for an unknown executor or a worker/thread count below 1 (before any work)."""
    if executor not in EXECUTORS:
        raise ValueError(f"--executor: got {executor!r}, expected one of {list(EXECUTORS)}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers: got {workers}, expected >= 1")
    if threads is not None and threads < 1:
        raise ValueError(f"--threads: got {threads}, expected >= 1")


def run_tasks(tasks: list[dict], *, executor: str = "pool", workers: int | None = None,
              address: str | None = None, threads: int | None = None, ray_options: dict | None = None) -> Iterator[dict]:
    """Dispatch to an executor. ``workers=None``: one per core (Ray: per cluster CPU); ``pool`` with 1
    worker runs serially.

    ``threads``: render threads per worker (Mitsuba/drjit); default cores // workers for the pool, the
    library's default (all cores) in serial, 1 per Ray task. ``ray_options``: keyword arguments of
    :func:`simcapture.dataset.ray_executor.run_ray` (``retries``, ``runtime_env``, ``stall_s``,
    ``stall_abort_s``, ``notify``, ``on_progress``)."""
    check_run_options(executor, workers, threads)
    if executor == "ray":
        from .ray_executor import run_ray

        return run_ray(tasks, workers, address, threads, **(ray_options or {}))
    n = workers or default_workers()
    return run_serial(tasks, threads) if n == 1 else run_pool(tasks, n, threads)
