"""RK4 steps per second: one MMG craft (scalar generated deriv), the physics model, and
batches of 1000 MMG and physics-model craft (numpy, arrays shaped (6, N)).

    python bench/bench_sim.py [--seconds 2] [--batch 1000] [--no-record]

Goals (issue 2): >= 30,000 steps/s for one MMG craft, >= 1,000,000 craft-steps/s batched.
Each figure is the best of 5 repeats (the machine is shared; the best is the least disturbed).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.integrate import rk4_step, rk4_step_batch  # noqa: E402
from sim.modelfile import default_model  # noqa: E402
from sim.physics import PhysicsModel  # noqa: E402
from sim.units import DEG  # noqa: E402

GOAL_ONE, GOAL_BATCH = 30_000, 1_000_000


def _best_rate(run, steps: int, repeats: int = 5) -> float:
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(steps)
        best = max(best, steps / (time.perf_counter() - t0))
    return best


def bench_scalar(model, seconds: float) -> float:
    f = model.deriv
    c, w, h = (10 * DEG, 0.7, 0.7, 0.0), (3.0, 0.7), 0.02

    def run(n):
        x = (0.0, 0.0, 0.0, 15.0, -0.5, 0.01)
        for _ in range(n):
            x = rk4_step(f, x, c, w, h)
        return x

    n = max(100, int(_best_rate(run, 200, 1) * seconds / 5))
    return _best_rate(run, n)


def bench_batch(model, n_craft: int, seconds: float) -> float:
    rng = np.random.default_rng(0)
    X = np.array([np.zeros(n_craft), np.zeros(n_craft), rng.uniform(-3, 3, n_craft),
                  rng.uniform(5, 20, n_craft), rng.uniform(-2, 2, n_craft), rng.uniform(-0.05, 0.05, n_craft)])
    C = np.array([rng.uniform(-0.3, 0.3, n_craft), rng.uniform(0, 1, n_craft), rng.uniform(0, 1, n_craft),
                  np.zeros(n_craft)])
    W = np.array([rng.uniform(0, 8, n_craft), rng.uniform(0, 6.28, n_craft)])
    f = model.deriv_batch

    def run(n):
        Y = X
        for _ in range(n):
            Y = rk4_step_batch(f, Y, C, W, 0.02)
        return Y

    n = max(5, int(_best_rate(run, 5, 1) * seconds / 5))
    return _best_rate(run, n) * n_craft


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0, help="approximate time per figure")
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--no-record", action="store_true", help="print only; do not write docs/benchmarks.md")
    a = ap.parse_args(argv)
    import os

    from sim.fit_default import fit
    phys = PhysicsModel()
    seed_mmg, _ = fit(phys, 5000)           # the seed's structure (mmg-3dof-v1), envelope fit
    dflt = default_model()                  # the default model file (its own structure)
    load0 = os.getloadavg()[0]
    rows = []
    for label, model in ((f"MMG {seed_mmg.structure} (seed structure)", seed_mmg),
                         (f"MMG {dflt.structure} (default model file)", dflt)):
        rows.append((f"one craft, {label}, scalar generated deriv + sim.integrate.rk4_step",
                     bench_scalar(model, a.seconds), GOAL_ONE))
        rows.append((f"batch of {a.batch} craft, {label}, deriv_batch + rk4_step_batch (craft-steps/s)",
                     bench_batch(model, a.batch, a.seconds), GOAL_BATCH))
    rows.append(("one physics-model craft, scalar deriv + rk4_step", bench_scalar(phys, a.seconds), None))
    rows.append((f"batch of {a.batch} physics-model craft, deriv_batch + rk4_step_batch (craft-steps/s)",
                 bench_batch(phys, a.batch, a.seconds), None))
    body = ["| case | RK4 steps/s | goal | met |", "|---|---|---|---|"]
    for name, rate, goal in rows:
        met = "-" if goal is None else ("yes" if rate >= goal else "NO")
        body.append(f"| {name} | {rate:,.0f} | {'-' if goal is None else f'>= {goal:,}'} | {met} |")
        print(f"{name}: {rate:,.0f} steps/s")
    body.append("")
    body.append(f"Best of 5 repeats, dt = 0.02 s, wind 3 m/s; load average {load0:.2f} at the start "
                f"(2 cores: above about 0.3 other work was running and the figures are low).")
    if not a.no_record:
        from bench._record import record
        record("sim", "\n".join(body), "python bench/bench_sim.py")


if __name__ == "__main__":
    main()
