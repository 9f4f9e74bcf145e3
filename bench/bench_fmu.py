"""The FMU export (ident.fmu): how long an export takes, how big the FMU is, how fast its native
code integrates, and how far its trajectory is from sim's.

    python bench/bench_fmu.py [--no-record]

- export: ``build_fmu`` of the default model file (code generation, C compile, zip), best and
  median of 5;
- native RK4 steps/s: FMPy's FMU2Slave, one ``doStep`` of 10 s (500 internal steps of 0.02 s) a
  call, so FMPy's per-call cost is spread; and ``simulate_fmu`` of a 150 s zig-zag at 0.02 s
  (one doStep, an input interpolation and a sample per step: what a co-simulation master pays);
- the zig-zag's largest position and heading errors against sim (tests/test_ident_fmu.py's limits:
  1e-6 m, 1e-8 rad).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ident.fmu import build_fmu  # noqa: E402
from sim.manoeuvres import zigzag  # noqa: E402
from sim.modelfile import DEFAULT_MODEL_PATH, model_from_dict  # noqa: E402
from sim.units import DEG  # noqa: E402
from sim.wind import WindScenario  # noqa: E402

INPUTS = ("rudder_deg", "pitch_port", "pitch_stbd", "bow_thruster", "wind_speed_mps", "wind_from_deg")


def native_steps_per_s(path: Path, seconds: float = 10.0, calls: int = 20) -> float:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(path))
    d = extract(str(path))
    try:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="bench")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        vr = {v.name: v.valueReference for v in md.modelVariables}
        fmu.setReal([vr["u0_mps"]], [15.0])
        fmu.exitInitializationMode()
        fmu.setReal([vr["rudder_deg"], vr["pitch_port"], vr["pitch_stbd"], vr["wind_speed_mps"]], [10.0, 0.6, 0.6, 3.0])
        t, best = 0.0, 0.0
        for _ in range(calls):
            t0 = time.perf_counter()
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=seconds)
            best = max(best, (seconds / 0.02) / (time.perf_counter() - t0))
            t += seconds
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(d, ignore_errors=True)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args(argv)
    from fmpy import simulate_fmu
    d = json.loads(DEFAULT_MODEL_PATH.read_text())
    times, data = [], b""
    for _ in range(5):
        t0 = time.perf_counter()
        data = build_fmu(d)
        times.append(time.perf_counter() - t0)
    src_only = build_fmu(d, sources_only=True)
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "craft.fmu"
        p.write_bytes(data)
        native = native_steps_per_s(p)
        model = model_from_dict(d)
        t0 = time.perf_counter()
        tr = zigzag(model, 10, wind=WindScenario(speed_mps=8.0, from_deg=45.0), log_dt=0.02, duration_s=150.0)
        t_sim = time.perf_counter() - t0
        sig = np.zeros(len(tr.t), dtype=[("time", float)] + [(n, float) for n in INPUTS])
        sig["time"], sig["rudder_deg"], sig["pitch_port"], sig["pitch_stbd"] = tr.t, tr.u[:, 0] / DEG, tr.u[:, 1], tr.u[:, 2]
        sig["bow_thruster"], sig["wind_speed_mps"], sig["wind_from_deg"] = tr.u[:, 3], tr.wind[:, 0], tr.wind[:, 1] / DEG
        x0 = tr.x[0]
        t0 = time.perf_counter()
        res = simulate_fmu(str(p), stop_time=float(tr.t[-1]), output_interval=0.02, input=sig,
                           start_values={"heading0_deg": x0[2] / DEG, "u0_mps": x0[3]})
        t_fmu = time.perf_counter() - t0
    dpos = float(np.max(np.hypot(res["x_m"] - tr.x[:, 0], res["y_m"] - tr.x[:, 1])))
    dpsi = float(np.max(np.abs((res["heading_deg"] * DEG - tr.x[:, 2] + np.pi) % (2 * np.pi) - np.pi)))
    steps = len(tr.t) - 1
    load = os.getloadavg()[0]
    body = f"""| figure | value |
|---|---|
| export of the default model (generate, compile, zip), best / median of 5 | {min(times):.2f} s / {statistics.median(times):.2f} s |
| FMU size, with the linux64 binary / sources only | {len(data):,} / {len(src_only):,} bytes |
| native RK4 steps/s (FMPy FMU2Slave, doStep of 10 s = 500 internal steps a call, best of 20) | {native:,.0f} |
| simulate_fmu, 150 s 10/10 zig-zag in 8 m/s wind at 0.02 s ({steps:,} doSteps with inputs) | {t_fmu:.2f} s |
| sim's own run of it (sim.manoeuvres.zigzag, Python RK4) | {t_sim:.2f} s |
| largest position / heading error against sim | {dpos:.1e} m / {dpsi:.1e} rad |

Load average {load:.2f} at the end (2 cores: above about 0.3 other work was running and the times are high).
"""
    print(body)
    if not a.no_record:
        from bench._record import record
        record("fmu-export", body, "python bench/bench_fmu.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
