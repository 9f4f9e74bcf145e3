"""Map a function over items, serially or on a Dask cluster, in order, with a progress bar.

    ap = argparse.ArgumentParser(); add_cluster_args(ap); a = ap.parse_args()
    with cluster_from_args(a) as c:              # --scheduler ADDRESS, --workers N, or neither
        results = c.map(one_seed, [(s, ...) for s in range(seeds)], label="seeds")

``map(fn, items)`` returns ``[fn(x) for x in items]`` (in the items' order, whatever order the
tasks finish in), so a study that gives each task its own seed gets the same numbers on a
cluster as serially.  Without ``--scheduler`` and ``--workers`` it runs in this process and never
imports ``distributed``; ``--scheduler tcp://host:8786`` uses a running cluster (its workers need
the project installed: ``pip install -e '.[cluster]'``); ``--workers N`` starts a LocalCluster of N
single-threaded worker processes for the call.  Functions of modules that are not installed
(``bench.*``, ``__main__``) travel by value (cloudpickle), so the workers need only sim/ and ident/.
The same digits: a matrix product's last bits depend on how many BLAS threads share it, and
Dask's nanny starts its workers with one (OMP_NUM_THREADS=1 and the like), so the commands call
``one_blas_thread()`` before numpy loads (as acv-ident does): the serial run computes with one
thread too.

The progress bar goes to stderr: one line per finished task, or one rewritten line on a terminal.
"""
from __future__ import annotations

import sys
import time

INSTALLED = ("ident", "sim", "app")        # packages the workers import by name
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> None:
    """One BLAS thread unless the environment says otherwise; call it before numpy is imported."""
    import os
    for v in BLAS_THREADS:
        os.environ.setdefault(v, "1")


def add_cluster_args(ap) -> None:
    """The two options of every study that can run on a cluster (one definition of them)."""
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run the tasks on this Dask scheduler's workers (tcp://host:8786; pip install -e '.[cluster]')")
    g.add_argument("--workers", type=int, metavar="N", default=None,
                   help="run the tasks on a local Dask cluster of N worker processes (default: serially here)")


def cluster_from_args(a) -> "Cluster":
    if a.workers is not None and a.workers < 1:
        raise SystemExit("--workers must be at least 1")
    return Cluster(scheduler=a.scheduler, workers=a.workers)


class Progress:
    """A text progress bar on ``stream`` (stderr): ``label: k/n done, t s``."""

    def __init__(self, label: str, n: int, stream=None, width: int = 30):
        self.label, self.n, self.k, self.width = label, n, 0, width
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def step(self) -> None:
        self.k += 1
        full = int(self.width * self.k / max(self.n, 1))
        line = (f"{self.label}: [{'#' * full}{'.' * (self.width - full)}] {self.k}/{self.n} "
                f"{time.perf_counter() - self.t0:.0f} s")
        if self.tty:
            self.stream.write("\r" + line + ("\n" if self.k >= self.n else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


class Cluster:
    """Where ``map`` runs its tasks: here (neither argument), a running scheduler, or a
    LocalCluster of ``workers`` processes started on entering and closed on leaving."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        self.scheduler, self.workers = scheduler, workers
        self.client = self._local = None

    @property
    def distributed(self) -> bool:
        return bool(self.scheduler or self.workers)

    def describe(self) -> str:
        if self.scheduler:
            return f"the Dask scheduler {self.scheduler}"
        if self.workers:
            return f"a local Dask cluster of {self.workers} worker process{'es' if self.workers > 1 else ''}"
        return "serially, in this process"

    def __enter__(self) -> "Cluster":
        if not self.distributed:
            return self
        import distributed
        if self.scheduler:
            self.client = distributed.Client(self.scheduler, timeout=30, set_as_default=False)
        else:
            self._local = distributed.LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                   dashboard_address=None)
            self.client = distributed.Client(self._local, set_as_default=False)
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self._local is not None:
            self._local.close()
        self.client = self._local = None

    def map(self, fn, items, label: str = "tasks", progress: bool = True) -> list:
        """``[fn(x) for x in items]`` in order, here or on the cluster."""
        items = list(items)
        bar = Progress(label, len(items)) if progress else None
        if self.client is None:
            out = []
            for x in items:
                out.append(fn(x))
                if bar:
                    bar.step()
            return out
        import distributed
        _by_value()
        futures = [self.client.submit(_call, fn, _Opaque(x), pure=False) for x in items]
        for _ in distributed.as_completed(futures, loop=self.client.loop):
            if bar:
                bar.step()
        return self.client.gather(futures)


class _Opaque:
    """An item passed as it is (Dask looks into tuples, lists and dicts for tasks and futures)."""

    def __init__(self, value):
        self.value = value


def _call(fn, item: _Opaque):
    return fn(item.value)


def _by_value() -> None:
    """Pickle the loaded bench.* modules by value: the workers cannot import them (not installed)."""
    import cloudpickle
    for name, mod in list(sys.modules.items()):
        if mod is not None and name.split(".")[0] == "bench":
            cloudpickle.register_pickle_by_value(mod)
