"""The consistency study on a Dask cluster: the same table as the serial run, the speed-up of two
workers against one, and the per-task overhead (issue 16).

Starts a real scheduler and N worker processes on 127.0.0.1 (``python -m dask scheduler`` /
``python -m dask worker --nthreads 1``), measures the overhead of trivial tasks (one round trip,
and the throughput of many), then runs ``python -m bench.study_consistency --seeds S --no-record``
serially and with ``--scheduler`` on 1 and on 2 workers, compares the outputs with the timings
masked (they must be equal to the last digit), and records the figures with ``uptime`` before and
after in docs/benchmarks.md ("dask cluster scaling").

    python -m bench.bench_cluster [--seeds 8] [--study-args "..."] [--no-record] [--overhead-only]
"""
from __future__ import annotations

import argparse
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
       "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

MASKS = [                                                   # the timings: the only parts allowed to differ
    (r"^running the identifications .*\n", ""),
    (r"(\| (?:ekf|oe|ls) \| [^|]+ \| )[0-9.]+( \|)", r"\1(t)\2"),
    (r": [0-9.]+ s; identified", ": (t) s; identified"),
    (r", \d+ s\)", ", (t) s)"),
    (r"time for (\d+) identifications: \d+ s", r"time for \1 identifications: (t) s"),
    (r"Whole study: [0-9.]+ min\.", "Whole study: (t) min."),
]


def untimed(text: str) -> str:
    for pat, rep in MASKS:
        text = re.sub(pat, rep, text, flags=re.M)
    return text


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "?"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def cluster(workers: int):
    import distributed
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)]
    procs += [subprocess.Popen([sys.executable, "-m", "dask", "worker", addr, "--host", "127.0.0.1", "--nthreads", "1",
                                "--no-dashboard"], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True) for _ in range(workers)]
    try:
        with distributed.Client(addr, timeout=60, set_as_default=False) as c:
            c.wait_for_workers(workers, timeout=120)
        yield addr
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)


def _nothing(x):
    return x


def overhead(addr: str, n: int = 400) -> dict:
    """Per-task overhead of trivial tasks: one task's round trip (median of 20) and the wall time
    per task of ``n`` submitted at once, through ident.cluster.Cluster.map."""
    import statistics

    import distributed

    from ident.cluster import Cluster
    with distributed.Client(addr, timeout=60, set_as_default=False) as c:
        c.submit(_nothing, 0, pure=False).result()          # warm: the function is known to the workers
        rt = []
        for k in range(20):
            t0 = time.perf_counter()
            c.submit(_nothing, k, pure=False).result()
            rt.append(time.perf_counter() - t0)
    with Cluster(scheduler=addr) as cl:
        cl.map(_nothing, range(10), progress=False)
        t0 = time.perf_counter()
        out = cl.map(_nothing, range(n), progress=False)
        dt = time.perf_counter() - t0
    assert out == list(range(n))
    return {"round_trip_ms": 1e3 * statistics.median(rt), "per_task_ms": 1e3 * dt / n, "n": n}


def run_study(args: list[str]) -> tuple[str, float]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "bench.study_consistency", *args], cwd=ROOT, env=ENV,
                       capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"study failed ({args}):\n{r.stderr[-3000:]}")
    return r.stdout, dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--study-args", default="", help="more options of bench.study_consistency")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--overhead-only", action="store_true")
    ap.add_argument("--out", default=None, help="keep the three outputs here (a directory)")
    a = ap.parse_args(argv)
    study = ["--seeds", str(a.seeds), "--no-record", *shlex.split(a.study_args)]
    up0 = uptime()
    print(f"before: {up0}", flush=True)
    ov = {}
    for w in (1, 2):
        with cluster(w) as addr:
            ov[w] = overhead(addr)
        print(f"overhead, {w} worker(s): {ov[w]}", flush=True)
    runs = {}
    if not a.overhead_only:
        runs["serial"] = run_study(study)
        print(f"serial: {runs['serial'][1]:.0f} s ({uptime()})", flush=True)
        for w in (1, 2):
            with cluster(w) as addr:
                runs[w] = run_study([*study, "--scheduler", addr])
            print(f"{w} worker(s): {runs[w][1]:.0f} s ({uptime()})", flush=True)
        if a.out:
            Path(a.out).mkdir(parents=True, exist_ok=True)
            for k, (text, _) in runs.items():
                (Path(a.out) / f"study_{k}.txt").write_text(text)
    up1 = uptime()
    lines = [f"Load before: `{up0}`; after: `{up1}` (2 cores, shared with other work).", "",
             "Per-task overhead of trivial tasks (a real scheduler and `dask worker --nthreads 1` processes on "
             "127.0.0.1, ident.cluster.Cluster.map):", "",
             "| workers | one task's round trip (median of 20) [ms] | wall time per task, "
             f"{ov[1]['n']} submitted at once [ms] |", "|---:|---:|---:|"]
    lines += [f"| {w} | {ov[w]['round_trip_ms']:.1f} | {ov[w]['per_task_ms']:.2f} |" for w in (1, 2)]
    if runs:
        same = {w: untimed(runs[w][0]) == untimed(runs["serial"][0]) for w in (1, 2)}
        lines += ["", f"`python -m bench.study_consistency {' '.join(study)}` serially and with `--scheduler` "
                      "(each identification a task: the noise-free variants, then each block's seeds):", "",
                  "| run | wall time [min] | speed-up against 1 worker | output equal to the serial run's "
                  "(timings masked) |", "|---|---:|---:|---|"]
        lines.append(f"| serial (this process) | {runs['serial'][1] / 60:.1f} | — | — |")
        for w in (1, 2):
            lines.append(f"| {w} worker{'s' if w > 1 else ''} | {runs[w][1] / 60:.1f} | "
                         f"{runs[1][1] / runs[w][1]:.2f} | {'**yes**' if same[w] else 'NO'} |")
        if not all(same.values()):
            import difflib
            for w in (1, 2):
                if not same[w]:
                    diff = list(difflib.unified_diff(untimed(runs["serial"][0]).splitlines(),
                                                     untimed(runs[w][0]).splitlines(), lineterm="", n=0))
                    lines += ["", f"Differences, {w} worker(s) (first 20 lines):", "", "```", *diff[:20], "```"]
    body = "\n".join(lines) + "\n"
    print(body)
    if not a.no_record:
        from bench._record import record
        record("dask cluster scaling", body, "python -m bench.bench_cluster " + " ".join(argv or sys.argv[1:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
