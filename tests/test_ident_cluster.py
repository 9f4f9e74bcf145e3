"""ident.cluster on a real Dask cluster (tests/dask_cluster.py: a scheduler and two worker processes
on 127.0.0.1): map keeps the items' order whatever order the tasks end in; serially it never
imports distributed; the consistency study's noisy seeds and ident.advice's candidates give the
same numbers, to the last digit, on the cluster as serially (each in a process of its own with
one BLAS thread, as the commands and Dask's workers have it)."""
from __future__ import annotations

import contextlib
import io
import os
import re
import subprocess
import sys
import time

import pytest

pytest.importorskip("distributed")

from dask_cluster import dask_cluster  # noqa: E402
from servers import ROOT  # noqa: E402

ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")]),
       "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with dask_cluster(tmp_path_factory.mktemp("dask"), workers=2) as c:
        yield c


def slow_square(x):
    time.sleep(0.05 * (5 - x))          # the first items end last
    return x * x, os.getpid()


def run(code: str, timeout: float = 300) -> str:
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_map_keeps_the_order_and_uses_both_workers(cluster):
    from ident.cluster import Cluster
    err = io.StringIO()
    with contextlib.redirect_stderr(err), Cluster(scheduler=cluster.address) as c:
        out = c.map(slow_square, range(6), label="squares")
    assert [v for v, _ in out] == [x * x for x in range(6)]
    assert {pid for _, pid in out} == set(cluster.worker_pids().values())     # ran on the two workers
    assert os.getpid() not in {pid for _, pid in out}
    bar = err.getvalue().splitlines()
    assert bar[-1].startswith("squares: [") and " 6/6 " in bar[-1], bar


def test_serially_distributed_is_never_imported():
    out = run("import sys\n"
              "from ident.cluster import Cluster\n"
              "with Cluster() as c:\n"
              "    print(c.map(abs, [-1, 2, -3], progress=False))\n"
              "print('distributed' in sys.modules)\n")
    assert out.split() == ["[1,", "2,", "3]", "False"]


NOISY = """
import sys
from bench.study_consistency import fit_set, initial_guess, noisy_block, reference_model
from ident.cluster import Cluster
truth = reference_model(); guess = initial_guess(truth)
make = lambda m, noise, seed: fit_set(m, noise=noise, seed=seed)
with Cluster(scheduler={address!r}) as c:
    lines, summary = noisy_block(truth, guess, make, 2, "ls", "t", short="s", cluster=c if {on_cluster} else None)
print("\\n".join(l for l in lines if not l.startswith("- time for")))
print(summary)
"""


def test_consistency_seeds_are_the_same_on_the_cluster_as_serially(cluster):
    untimed = lambda text: re.sub(r", \d+ s\)", ", (time) s)", text)        # noqa: E731 - the block's time
    serial = untimed(run(NOISY.format(address=cluster.address, on_cluster=False)))
    spread = untimed(run(NOISY.format(address=cluster.address, on_cluster=True)))
    assert "| X_Hu | 2 |" in serial and "coefficients within 3%" in serial, serial
    assert spread == serial


def test_advice_is_the_same_on_the_cluster_as_serially(cluster, tmp_path):
    from sim.cli import main as acv_sim
    logs = []
    for a in ("10", "20"):
        p = tmp_path / f"zz{a}.csv"
        with contextlib.redirect_stdout(io.StringIO()):
            assert acv_sim(["zigzag", a, "--duration-s", "60", "--seed", "1", "--out", str(p)]) == 0
        logs.append(str(p))
    outs = []
    for extra in ([], ["--scheduler", cluster.address]):
        js = tmp_path / f"advice{len(outs)}.json"
        r = subprocess.run([sys.executable, "-m", "ident.advice", str(ROOT / "sim/data/default_mmg.json"), *logs,
                            "--json", str(js), *extra], cwd=ROOT, env=ENV, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        outs.append(js.read_text())
    assert '"candidates"' in outs[0] and outs[1] == outs[0]
