"""Where the tiles run: in this process (default), a Dask ``LocalCluster`` of K worker
processes (``--workers K``), or an existing Dask distributed cluster (``--scheduler
tcp://HOST:PORT``).

``engine.run(fn, job, tiles)`` calls ``fn(job, a, b)`` for every tile and yields the results as
they complete.  On a cluster the job (segments, their index, tools; a few MB) is scattered
once to every worker and each tile is one task; a task writes its own chunks of the Zarr store,
so only small results pass through the scheduler.
"""
from __future__ import annotations

import os


class InProcess:
    """Tiles one after another in this process (the sweep itself uses every core)."""
    name = "in-process"
    workers = 1

    def run(self, fn, job, tiles):
        """A tile's chunks are compressed and written by a thread while the next tile is
        swept (``fn`` returns the future of that write when given ``writer``)."""
        from concurrent.futures import Future, ThreadPoolExecutor
        with ThreadPoolExecutor(1, thread_name_prefix="dexelmill-tile-write") as ex:
            pending = None
            for a, b in tiles:
                r = fn(job, a, b, writer=ex)
                if pending is not None:
                    yield pending.result()
                    pending = None
                if isinstance(r, Future):
                    pending = r
                else:
                    yield r
            if pending is not None:
                yield pending.result()

    def close(self):
        pass


class DaskEngine:
    """Tiles as Dask tasks: ``workers`` K starts a LocalCluster of K processes (one thread
    each; the sweep in a worker uses cores // K threads); ``scheduler`` connects to a
    running cluster."""

    def __init__(self, workers=None, scheduler=None):
        from distributed import Client, LocalCluster
        self.cluster = None
        self.threads = None        # a running cluster's workers: their own default
        if scheduler:
            self.name = f"dask {scheduler}"
            try:
                self.client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                from cam.errors import InputError
                raise InputError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None
        else:
            k = int(workers)
            self.name = f"dask LocalCluster({k})"
            # the sweep threads of each task (sim.tiled.TileJob.threads)
            self.threads = max(1, (os.cpu_count() or 1) // k)
            self.cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True,
                                        dashboard_address=":0", silence_logs=40)
            self.client = Client(self.cluster)
        self.workers = len(self.client.scheduler_info(n_workers=-1).get("workers", {})) \
            if _takes_n_workers() else len(self.client.scheduler_info().get("workers", {}))

    def run(self, fn, job, tiles):
        from distributed import as_completed
        jf = self.client.scatter(job, broadcast=True)
        # one key per function, tile and job (the analysis runs several passes per tile)
        name = getattr(fn, "__name__", "tile")
        futs = [self.client.submit(fn, jf, a, b, pure=False, key=f"dexelmill-{name}-{a}-{b}-"
                                   f"{job.key}") for a, b in tiles]
        for f in as_completed(futs):
            yield f.result()
            f.release()

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def _takes_n_workers() -> bool:
    import inspect
    from distributed import Client
    try:
        return "n_workers" in inspect.signature(Client.scheduler_info).parameters
    except (TypeError, ValueError):
        return False


def make_engine(workers=None, scheduler=None):
    if scheduler:
        return DaskEngine(scheduler=scheduler)
    if workers and int(workers) >= 1:
        return DaskEngine(workers=int(workers))
    return InProcess()


__all__ = ["InProcess", "DaskEngine", "make_engine"]
