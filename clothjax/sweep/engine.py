"""Where a sweep's tasks run: worker processes on this machine, or a Dask cluster.

An engine takes the spec (its canonical text) and the task indices to run and yields each
task's result (`tasks.run_task`'s dict) as it finishes, in any order. Workers are long
lived: each keeps its compiled programs from one task to the next, so a worker compiles
once per mesh topology, not once per task.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Iterable, Iterator

from .tasks import run_task

CRASHES_ALLOWED = 2
"""Times a task may take its worker process down before it is recorded as failed."""

QUIET_DASK = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
              "distributed.admin.system-monitor.interval": "2s", "distributed.worker.memory.monitor-interval": "1s"}
"""Dask settings of the local cluster the dask engine starts. Its defaults sample every
worker's stacks every 10 ms and tick every 20 ms: on a 2-core machine the scheduler's and
workers' event loops then took 15 % of a core and the drapes ran 20–35 % slower than in
the local engine's workers; with these, 10 % and 13 %."""


def _crashed(index: int, why: str) -> dict:
    return {"index": int(index), "status": "failed", "outputs": {}, "error": why, "time_s": float("nan"),
            "worker": ""}


class AbstractEngine(abc.ABC):
    """Runs tasks; `workers` is how many at once."""

    workers: int

    @abc.abstractmethod
    def results(self, spec_text: str, indices: Iterable[int]) -> Iterator[dict]:
        """Each task's result as it finishes."""

    def describe(self) -> str:
        return f"{type(self).__name__.removesuffix('Engine').lower()} engine, {self.workers} workers"


class LocalEngine(AbstractEngine):
    """One worker process per core (spawned, each on its share of the cores' threads).

    Args:
        workers: processes (default: the number of cores). 0 runs the tasks one after
            another in this process (no start-up cost; its compiled programs stay here).
        threads_per_worker: XLA and BLAS threads of each worker (default: cores ÷ workers).
    """

    def __init__(self, workers: int | None = None, threads_per_worker: int | None = None):
        cores = os.cpu_count() or 1
        self.workers = cores if workers is None else int(workers)
        if self.workers < 0:
            raise ValueError(f"workers must be 0 (this process) or more, got {workers}")
        self.threads = threads_per_worker or max(1, cores // max(self.workers, 1))

    def describe(self) -> str:
        if self.workers == 0:
            return "local engine, in this process"
        return f"local engine, {self.workers} worker processes × {self.threads} threads"

    def results(self, spec_text, indices):
        if self.workers == 0:
            for i in indices:
                yield run_task(spec_text, i)
            return
        yield from self._pool(spec_text, list(indices))

    def _pool(self, spec_text, todo):
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        crashes: dict[int, int] = {}
        todo.reverse()  # pop() takes them in order
        while todo:
            # spawn, not fork: jax's threads do not survive a fork
            with ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                running = {}
                broken = False
                while (todo or running) and not broken:
                    while todo and len(running) < 2 * self.workers:  # a few queued: workers never wait
                        i = todo.pop()
                        running[pool.submit(run_task, spec_text, i, self.threads)] = i
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                    for fut in done:
                        i = running.pop(fut)
                        try:
                            yield fut.result()
                        except BrokenProcessPool:
                            broken = True
                            crashes[i] = crashes.get(i, 0) + 1
                            if crashes[i] >= CRASHES_ALLOWED:
                                yield _crashed(i, f"the worker process died {crashes[i]} times running this "
                                                  "task (out of memory? a crash in a native library?)")
                            else:
                                todo.append(i)
                if broken:  # the pool is unusable: rerun what it was running in a new one
                    for fut, i in running.items():
                        todo.append(i)


class DaskEngine(AbstractEngine):
    """A `dask.distributed` cluster: one at `scheduler` (e.g. "tcp://10.0.0.5:8786"), or,
    without one, a local cluster on loopback of `workers` single-threaded worker processes.
    Tasks whose worker dies are rerun by Dask on another worker; after Dask's allowed
    failures (3 by default) the task is recorded as failed."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        self.scheduler = scheduler
        self.workers = (os.cpu_count() or 1) if workers is None else int(workers)
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")

    def describe(self) -> str:
        where = self.scheduler or f"local cluster of {self.workers} workers"
        return f"dask engine, {where}"

    def _client(self):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ValueError("the dask engine needs dask.distributed: pip install 'clothjax[dask]'") from None
        if self.scheduler:
            return Client(self.scheduler, timeout="20s"), None, None
        import dask

        cores = os.cpu_count() or 1
        with dask.config.set(QUIET_DASK):  # the workers take the config they were started with
            cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None)
        return Client(cluster), cluster, max(1, cores // self.workers)

    def results(self, spec_text, indices):
        import hashlib

        from dask.distributed import as_completed

        client, cluster, threads = self._client()
        tag = hashlib.sha256(spec_text.encode()).hexdigest()[:12]
        try:
            futures = {client.submit(run_task, spec_text, i, threads, key=f"clothjax-{tag}-{i}", pure=False): i
                       for i in indices}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    yield fut.result()
                except Exception as e:  # the cluster's failure (e.g. KilledWorker), not the task's
                    yield _crashed(i, f"dask could not run this task: {type(e).__name__}: {e}")
                fut.release()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def engine(name: str = "local", *, workers: int | None = None, scheduler: str | None = None) -> AbstractEngine:
    """The engine called `name` ("local" or "dask")."""
    if name == "local":
        if scheduler:
            raise ValueError("--scheduler is for the dask engine")
        return LocalEngine(workers)
    if name == "dask":
        return DaskEngine(scheduler, workers)
    raise ValueError(f"unknown engine {name!r}: use local or dask")
