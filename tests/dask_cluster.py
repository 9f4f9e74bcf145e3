"""A real Dask cluster on 127.0.0.1 for tests: ``python -m dask scheduler`` and ``python -m dask
worker`` processes (each worker under its nanny, which starts it again when it is killed).

    with dask_cluster(tmp_path, workers=2) as c:
        c.address            # tcp://127.0.0.1:PORT
        c.worker_pids()      # {worker address: pid of the worker process}

Skipped (pytest.importorskip) without ``distributed`` (pip install -e '.[cluster]').
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from servers import ROOT, free_port


@dataclass
class Cluster:
    address: str
    procs: list = field(default_factory=list)
    logs: list = field(default_factory=list)

    def client(self):
        import distributed
        return distributed.Client(self.address, timeout=30, set_as_default=False)

    def worker_pids(self) -> dict[str, int]:
        with self.client() as c:
            return c.run(os.getpid)

    def log(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-4000:]}" for p in self.logs if p.exists())


def _env() -> dict:
    e = {k: v for k, v in os.environ.items() if not k.startswith("ACV_")}
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests"), *filter(None, [e.get("PYTHONPATH")])])
    e["PYTHONUNBUFFERED"] = "1"
    return e


def wait_workers(address: str, n: int, timeout: float = 60.0) -> None:
    import distributed
    with distributed.Client(address, timeout=timeout, set_as_default=False) as c:
        c.wait_for_workers(n, timeout=timeout)


@contextmanager
def dask_cluster(tmp: Path, workers: int = 2, nthreads: int = 1, timeout: float = 90.0,
                 allowed_failures: int | None = None):
    """``allowed_failures``: the scheduler's distributed.scheduler.allowed-failures (Dask's default 3):
    a task whose workers died more often than that fails with KilledWorker."""
    pytest.importorskip("distributed")
    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    c = Cluster(address)
    env = _env()
    if allowed_failures is not None:
        env["DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES"] = str(allowed_failures)

    def start(name, args):
        log = tmp / f"{name}.log"
        with open(log, "w") as f:
            c.procs.append(subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=ROOT, env=env,
                                            stdout=f, stderr=subprocess.STDOUT, start_new_session=True))
        c.logs.append(log)

    try:
        start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"])
        for k in range(workers):
            start(f"worker{k}", ["worker", address, "--host", "127.0.0.1", "--nthreads", str(nthreads),
                                 "--nworkers", "1", "--no-dashboard", "--name", f"w{k}"])
        try:
            wait_workers(address, workers, timeout)
        except Exception as e:  # noqa: BLE001
            raise RuntimeError(f"the Dask cluster did not start: {e}\n{c.log()}") from None
        yield c
    finally:
        for p in reversed(c.procs):          # workers (and their nannies) first, then the scheduler
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(c.procs):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)

