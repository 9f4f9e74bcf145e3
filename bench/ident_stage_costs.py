"""Measured cost of each stage of ``ident.identify`` per sample (the weights of its progress).

Runs identify on the standard zig-zags (bench.bench_ident.standard_set, default model) with a
progress callback that stamps the time of every message, and prints per stage the CPU seconds
per sample (EKF: per sample and pass; output error: per sample and evaluation).

    python -m bench.ident_stage_costs
"""
from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main() -> int:
    from bench.bench_ident import perturbed, standard_set
    from ident import identify
    from sim.modelfile import default_model
    m = default_model()
    logs = standard_set(m)
    n = sum(len(lg.t) for lg in logs)
    t0 = time.process_time()
    from ident import compiled, ekf_kernel
    ekf_kernel.warm()
    compiled.functions(m)
    load = time.process_time() - t0
    out = {"compiled code load [s]": load}  # noqa: F841
    short = [lg.copy(**{}) for lg in logs]
    from sim.triallog import TrialLog
    warm = [TrialLog.from_trajectory(__import__("sim.manoeuvres", fromlist=["zigzag"]).zigzag(m, 10, duration_s=30))]
    for method in ("ekf", "ls", "oe"):             # first calls: numba's cached code loaded, scipy imported
        identify(warm, method, {"oe_max_nfev": 2}, base_model=m)
    t1 = time.process_time()
    out["compiled code load and first calls [s]"] = t1 - t0
    for method, opts in (("ekf", {"identifiability": False}), ("ls", {"identifiability": False}),
                         ("oe", {"identifiability": False, "oe_start": "ls"})):
        c0 = time.process_time()
        r = identify(logs, method, opts, base_model=perturbed(m))
        c = time.process_time() - c0
        if method == "ekf":
            out["ekf [s per sample and pass]"] = c / (n * 3)
        elif method == "ls":
            out["ls [s per sample]"] = c / n
        else:
            nfev = int(r.extra["oe"].get("nfev", 30))
            out["oe (after ls) [s per sample and evaluation]"] = (c - out["ls [s per sample]"] * n) / (n * max(nfev, 1))
    c0 = time.process_time()
    from ident import identifiability
    identifiability.analyse(r.model, logs, list(r.free), None, r)
    out["analysis [s per sample]"] = (time.process_time() - c0) / n
    for k, v in out.items():
        print(f"{k}: {v:.3g}")
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
