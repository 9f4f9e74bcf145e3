"""A/B timing of the batch EKF pass (AugmentedEKF.run_trial, compiled kernel) between two source
trees, e.g. before and after the filter became the per-sample TrialFilter:

    git worktree add /tmp/ekf-old 8fccac5
    python -m bench.ekf_step_ab --old /tmp/ekf-old [--rounds 5] [--passes 20] [--no-record]

Each round runs one process per tree, alternately (old, new, old, new, ...), on the same trial (a
200 s noisy 15/15 zig-zag, 10 Hz, 6 free coefficients); each process warms the kernel, then times
``--passes`` passes with a full gc.collect() before each, as CPU time of its thread
(time.thread_time: a loaded machine's waiting for a core is not counted; wall time printed too).
Printed and recorded: per tree, the median over the rounds of each process's median and minimum
(us per sample).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

ONE = r'''
import gc, json, sys, time
import numpy as np
from ident.ekf import AugmentedEKF, FilterSettings
from ident.data import prepare_trial
from ident.trials import zigzag_trial
from sim.modelfile import default_model
from sim.noise import NoiseModel
m = default_model()
tr = prepare_trial(NoiseModel(seed=3).apply(zigzag_trial(m, 15.0, duration_s=200.0)))
FREE = ["Y_Hv", "N_Hv", "N_Hr", "C_R2", "C_R3", "X_Hu"]
names = list(m.coefficient_names); free = [names.index(n) for n in FREE]
theta0 = np.array(m.theta, float); scale = 0.3 * np.abs(theta0[free])
ekf = AugmentedEKF(m, free, theta0, scale, FilterSettings(kernel="numba")); ekf.warm()
ekf.run_trial(tr)
cpu, wall = [], []
for rep in range(int(sys.argv[1])):
    ekf.z = np.zeros(len(free)); ekf.Pzz = np.eye(len(free))
    gc.collect()
    c0, w0 = time.thread_time(), time.perf_counter()
    ekf.run_trial(tr)
    cpu.append(time.thread_time() - c0); wall.append(time.perf_counter() - w0)
N = len(tr.t)
print(json.dumps({"cpu_median": 1e6 * float(np.median(cpu)) / N, "cpu_min": 1e6 * min(cpu) / N,
                  "wall_median": 1e6 * float(np.median(wall)) / N}))
'''


def one(tree: Path, passes: int) -> dict:
    import os
    env = {**os.environ, "PYTHONPATH": str(tree)}
    r = subprocess.run(["nice", "-n", "5", sys.executable, "-c", ONE, str(passes)], cwd=tree, env=env,
                       capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old", required=True, type=Path, help="the other source tree (a git worktree)")
    p.add_argument("--new", type=Path, default=ROOT)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--passes", type=int, default=20)
    p.add_argument("--no-record", action="store_true")
    a = p.parse_args(argv)
    load0 = uptime()
    runs = {"old": [], "new": []}
    for k in range(a.rounds):
        for name, tree in (("old", a.old), ("new", a.new)):
            r = one(tree, a.passes)
            runs[name].append(r)
            print(f"round {k + 1} {name}: cpu median {r['cpu_median']:.2f} min {r['cpu_min']:.2f}, "
                  f"wall median {r['wall_median']:.2f} us/sample", flush=True)
    load1 = uptime()
    med = {n: {q: float(np.median([r[q] for r in rs])) for q in ("cpu_median", "cpu_min", "wall_median")}
           for n, rs in runs.items()}
    for n in ("old", "new"):
        print(f"{n}: medians over {a.rounds} rounds: cpu median {med[n]['cpu_median']:.2f}, cpu min "
              f"{med[n]['cpu_min']:.2f}, wall median {med[n]['wall_median']:.2f} us/sample")
    print("load before:", load0, "\nload after:", load1)
    if not a.no_record:
        from bench._record import record
        old_rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=a.old, capture_output=True,
                                 text=True).stdout.strip()
        rows = ["| tree | CPU us/sample, median of process medians | CPU us/sample, median of process minima | "
                "wall us/sample, median of process medians |", "|---|---|---|---|"]
        for n, label in (("old", f"old ({old_rev})"), ("new", "new (this commit)")):
            rows.append(f"| {label} | {med[n]['cpu_median']:.2f} | {med[n]['cpu_min']:.2f} | {med[n]['wall_median']:.2f} |")
        body = "\n".join([f"Load before: `{load0}`; after: `{load1}`.", "",
                          f"{a.rounds} rounds, old and new processes alternately, {a.passes} passes each over a 200 s "
                          "noisy 15/15 zig-zag (2001 samples, 6 free, compiled kernel), gc.collect() before each pass.",
                          "", *rows])
        record("ekf-step-ab", body, "python -m bench.ekf_step_ab " + " ".join(argv or sys.argv[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
