"""``acv-sim``: simulate a manoeuvre, write its trial log, print its metrics.

    acv-sim zigzag 15 15 --speed-kn 30 --out z15.csv
    acv-sim turn 10 --speed-kn 30 --wind 2@45 --out t10.csv
    acv-sim run --schedule commands.csv --out run.csv
    acv-sim ident-input --duration-s 300 --seed 1 --out id.csv

Bad arguments and bad input files end with an argparse-style message and exit code 2; a
simulation that fails (diverges) or an output that cannot be written exits 1.  Degrees, knots
and Hz at this edge; SI inside.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from . import manoeuvres, physics
from .integrate import DEFAULT_ACTUATORS
from .modelfile import ModelFileError, load_named
from .noise import NoiseModel
from .triallog import (CHANNEL_GROUPS, MAX_DURATION_S, MIN_TIME_STEP_S, TrialLog, TrialLogError,
                       read_schedule, with_channel_rates, write_trial_log)
from .units import DEG
from .wind import WindScenario, parse_wind

RUDDER_MAX_DEG = DEFAULT_ACTUATORS.rudder_max / DEG
MAX_SPEED_KN = 100.0       # a sanity bound on --speed-kn (the LCAC does 40-45 kn)


# -- argument types -----------------------------------------------------------------------
def _finite(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {s!r}")
    return v


def _positive(s: str) -> float:
    v = _finite(s)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s!r}")
    return v


def _nonneg(s: str) -> float:
    v = _finite(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s!r}")
    return v


def _seed(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s!r}")
    return v


def _wind(s: str) -> WindScenario:
    try:
        return parse_wind(s)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _channel_hz(s: str) -> dict:
    """"x=1,u=5" -> {"x": 1.0, "u": 5.0} (sim.triallog.with_channel_rates)."""
    out = {}
    for part in s.split(","):
        key, sep, val = part.strip().partition("=")
        key = key.strip()
        if not sep or key not in CHANNEL_GROUPS:
            raise argparse.ArgumentTypeError(f"{part.strip()!r}: expected CHANNEL=HZ with CHANNEL one of "
                                             f"{', '.join(CHANNEL_GROUPS)}, e.g. x=1,u=5")
        try:
            hz = float(val)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{part.strip()!r}: {val.strip()!r} is not a number of Hz") from None
        if not (math.isfinite(hz) and hz > 0):
            raise argparse.ArgumentTypeError(f"{part.strip()!r}: the rate must be a positive number of Hz")
        out[key] = hz
    return out


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("craft, environment and log")
    g.add_argument("--model", default="physics",
                   help="physics (default), mmg (the default MMG model file "
                        "sim/data/default_mmg.json) or a model FILE.json")
    g.add_argument("--params", metavar="FILE.json",
                   help="JSON object overriding physics-model parameters (PhysicsParams "
                        "fields, e.g. {\"mass\": 170000}); unknown keys are an error")
    g.add_argument("--noise", choices=("default", "none"), default="default",
                   help="measurement noise on the logged states (default: default = position "
                        "0.5 m, heading 0.2 deg, yaw rate 0.1 deg/s, velocities 0.05 m/s)")
    g.add_argument("--seed", type=_seed, default=0,
                   help="seed of the noise, the gusts and the identification input (default 0)")
    g.add_argument("--duration-s", type=_positive, help="length of the run [s]")
    g.add_argument("--dt", type=_positive, default=0.02, help="integration step [s] (default 0.02)")
    g.add_argument("--log-hz", type=_positive, default=10.0,
                   help="rows per second in the log (default 10); 1/log-hz must be a "
                        "multiple of dt")
    g.add_argument("--speed-kn", type=_nonneg, default=30.0, help="initial speed [kn] (default 30)")
    g.add_argument("--heading-deg", type=_finite, default=0.0,
                   help="initial heading [deg from north] (default 0)")
    g.add_argument("--wind", type=_wind, default=WindScenario(), metavar="SPEED@FROM",
                   help="mean wind: speed [m/s] @ direction it comes from [deg], e.g. 2@45")
    g.add_argument("--gust-speed", type=_nonneg, default=0.0,
                   help="gust speed bound [m/s] (seed section IV: 1)")
    g.add_argument("--gust-dir", type=_nonneg, default=0.0,
                   help="gust direction bound [deg] (seed section IV: 5)")
    g.add_argument("--channel-hz", type=_channel_hz, default={}, metavar="CH=HZ,...",
                   help="log some channels at lower rates, as separate sensors would, e.g. x=1,u=5: "
                        "positions (x and y) at 1 Hz, velocities (u and v) at 5 Hz; channels x, psi, "
                        "u, r; the other rows get empty cells")
    g.add_argument("--out", metavar="FILE.csv", help="trial log to write (CSV)")

    p = argparse.ArgumentParser(prog="acv-sim", description="Simulate an ACV manoeuvre, write "
                                "its trial log (docs/trial-log-format.md), print its metrics.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    z = sub.add_parser("zigzag", parents=[common], help="m/n zig-zag",
                       description="m/n zig-zag: rudder to m deg, reversed at n deg heading change.")
    z.add_argument("m", type=_positive, help="rudder angle [deg]")
    z.add_argument("n", type=_positive, nargs="?", help="switching heading change [deg] (default m)")
    z.add_argument("--port-first", action="store_true", help="first rudder to port")
    t = sub.add_parser("turn", parents=[common], help="turning circle",
                       description="Turning circle: rudder held (negative: to port).")
    t.add_argument("rudder", type=_finite, help="rudder angle [deg], + to starboard")
    r = sub.add_parser("run", parents=[common], help="run a command schedule file",
                       description="Run a schedule CSV (time_s, rudder_deg, pitch_port, "
                                   "pitch_stbd, optional bow_thruster; held between rows).")
    r.add_argument("--schedule", required=True, metavar="FILE.csv", help="the schedule file")
    i = sub.add_parser("ident-input", parents=[common], help="identification input",
                   description="Random multi-step rudder with pitch and bow-thruster changes "
                               "(sim.manoeuvres.identification_input), default 300 s.")
    # listed for --help only: main() hands "acv-sim stream ..." to stream_main before parsing
    sub.add_parser("stream", add_help=False, help="a simulated sea trial sent to a telemetry endpoint "
                                                  "(acv-sim stream --help)")
    p.subcommand_parsers = {"zigzag": z, "turn": t, "run": r, "ident-input": i}
    return p


# -- building the run ---------------------------------------------------------------------
def _load_model(p, a):
    try:
        model = load_named(a.model)
    except (ModelFileError, OSError) as e:
        p.error(f"--model {a.model}: {e}")
    if a.params is None:
        return model
    if not isinstance(model, physics.PhysicsModel):
        p.error(f"--params overrides physics-model parameters; --model {a.model} is not a "
                "physics model")
    try:
        over = json.loads(Path(a.params).read_text(encoding="utf-8"))
    except OSError as e:
        p.error(f"--params {a.params}: cannot read it ({e.strerror or e})")
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        p.error(f"--params {a.params}: not valid JSON ({e})")
    if not isinstance(over, dict):
        p.error(f"--params {a.params}: must be a JSON object of parameter: value")
    flat = {k: v for k, v in over.items() if k != "propulsion"}
    for k, v in list(flat.items()) + list((over.get("propulsion") or {}).items()
                                           if isinstance(over.get("propulsion"), dict) else []):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            p.error(f"--params {a.params}: {k!r} must be a finite number, got {v!r}")
    if "propulsion" in over and not isinstance(over["propulsion"], dict):
        p.error(f"--params {a.params}: 'propulsion' must be an object")
    base = model.params.to_dict()
    unknown = sorted(set(over.get("propulsion", {})) - set(base["propulsion"]))
    if unknown:
        p.error(f"--params {a.params}: unknown propulsion parameter(s) {unknown}; known: "
                f"{', '.join(base['propulsion'])}")
    for k in ("mass", "Iz"):
        if k in flat and flat[k] <= 0:
            p.error(f"--params {a.params}: {k!r} must be > 0, got {flat[k]!r}")
    merged = {**base, **flat, "propulsion": {**base["propulsion"], **over.get("propulsion", {})}}
    try:
        params = physics.PhysicsParams.from_dict(merged)
    except (TypeError, ValueError) as e:
        p.error(f"--params {a.params}: {e}; known: "
                f"{', '.join(k for k in base)}")
    return physics.PhysicsModel(params, name=f"{model.name} ({Path(a.params).name})")


def _wind_scenario(a) -> WindScenario:
    return replace(a.wind, gust_speed_mps=a.gust_speed, gust_dir_deg=a.gust_dir, seed=a.seed,
                   _cache={})


def _describe_wind(w: WindScenario) -> str:
    if w.speed_mps == 0 and w.gust_speed_mps == 0 and w.gust_dir_deg == 0:
        return "calm"
    s = f"{w.speed_mps:g} m/s from {w.from_deg:g} deg"
    if w.gust_speed_mps or w.gust_dir_deg:
        s += (f", gusts +-{w.gust_speed_mps:g} m/s +-{w.gust_dir_deg:g} deg "
              f"(tau {w.gust_tau_s:g} s, seed {w.seed})")
    return s


def _log_dt(p, a) -> float:
    log_dt = 1.0 / a.log_hz
    k = log_dt / a.dt
    if a.dt > 1.0:
        p.error(f"--dt {a.dt:g} s is too long for RK4 on this craft (at most 1 s)")
    if log_dt < MIN_TIME_STEP_S:
        p.error(f"--log-hz {a.log_hz:g}: a trial log has at most {1 / MIN_TIME_STEP_S:g} Hz "
                "(docs/trial-log-format.md, Limits)")
    if a.duration_s is not None and a.duration_s > MAX_DURATION_S:
        p.error(f"--duration-s {a.duration_s:g}: a trial log covers at most {MAX_DURATION_S:g} s "
                "(docs/trial-log-format.md, Limits)")
    if k < 1 - 1e-9 or abs(k - round(k)) > 1e-6:
        p.error(f"--log-hz {a.log_hz:g}: the log interval 1/{a.log_hz:g} s must be a whole "
                f"multiple of --dt {a.dt:g} s")
    return log_dt


def _simulate(p, a, model, wind, log_dt):
    kw = dict(speed_kn=a.speed_kn, heading_deg=a.heading_deg, duration_s=a.duration_s,
              wind=wind, dt=a.dt, log_dt=log_dt)
    if a.command == "zigzag":
        if a.m > RUDDER_MAX_DEG:
            p.error(f"zig-zag rudder {a.m:g} deg is beyond the actuator limit of "
                    f"{RUDDER_MAX_DEG:g} deg")
        n = a.m if a.n is None else a.n
        if n >= 180:
            p.error(f"zig-zag switching angle {n:g} deg must be below 180 deg")
        return manoeuvres.zigzag(model, a.m, n, port_first=a.port_first, **kw)
    if a.command == "turn":
        if not 0 < abs(a.rudder) <= RUDDER_MAX_DEG:
            p.error(f"turn rudder must be non-zero and within +-{RUDDER_MAX_DEG:g} deg (the "
                    f"actuator limit), got {a.rudder:g}")
        return manoeuvres.turning_circle(model, a.rudder, **kw)
    if a.command == "run":
        try:
            sched, _, warnings = read_schedule(Path(a.schedule), name=a.schedule)
        except TrialLogError as e:
            p.error(f"--schedule: {e}")
        for w in warnings:
            print(f"acv-sim: warning: {w}", file=sys.stderr)
        return manoeuvres.run_schedule(model, sched, **kw)
    # ident-input
    sched = manoeuvres.identification_input(duration_s=a.duration_s or 300.0, seed=a.seed)
    kw["duration_s"] = a.duration_s or 300.0
    traj = manoeuvres.run_schedule(model, sched, **kw)
    traj.meta["manoeuvre"] = "identification input"
    return traj


# -- metrics ------------------------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, float):
        return "n/a" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def metrics_table(truth: TrialLog, logged: TrialLog | None = None) -> str:
    """Markdown table of the manoeuvre metrics (sim.metrics.metrics_for_log) of the
    noise-free log and, when given, of the noisy log as written."""
    try:
        from .metrics import metrics_for_log
    except ImportError:
        return "(no metrics: sim.metrics is not available in this checkout)"
    if str(truth.meta.get("manoeuvre", "")).startswith("identification"):
        return "(no standard manoeuvre metrics for an identification input)"
    cols = [("simulated", metrics_for_log(truth))]
    if logged is not None:
        cols.append(("logged (with noise)", metrics_for_log(logged)))
    keys = [k for k in cols[0][1] if k != "reasons"]
    out = ["| metric | " + " | ".join(c[0] for c in cols) + " |",
           "|---|" + "---|" * len(cols)]
    out += [f"| {k} | " + " | ".join(_fmt(c[1].get(k, "")) for c in cols) + " |" for k in keys]
    for name, m in cols:
        for why in m.get("reasons", []):
            out.append(f"| note ({name}) | {why} |" + " |" * (len(cols) - 1))
    return "\n".join(out)


# -- main ---------------------------------------------------------------------------------
STREAM_HELP = """acv-sim stream: a simulated sea trial sent to a telemetry endpoint (docs/protocol.md).

    acv-sim stream [--url http://127.0.0.1:8000] --token INSTRUCTOR_TOKEN [--speed 20]
                   [--name NAME] [--options FILE.json] (LOG.csv | COMMAND ARGS...)

LOG.csv: an existing trial log; or an acv-sim COMMAND with its arguments (zigzag 15, turn 25
--wind 10@45 --model hidden.json, ...: simulated with the default measurement noise unless
--noise none, the craft its --model, e.g. a hidden model file).  --speed: times real time."""


def stream_main(argv: list) -> int:
    """acv-sim stream (the WebSocket client is ident.stream_client: sim itself stays numpy/scipy)."""
    import argparse
    import tempfile
    sp = argparse.ArgumentParser(prog="acv-sim stream", description=STREAM_HELP,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sp.add_argument("--url", default="http://127.0.0.1:8000")
    sp.add_argument("--token", required=True, help="the instructor token")
    sp.add_argument("--speed", type=_positive, default=1.0, help="times real time (default 1)")
    sp.add_argument("--name", default=None)
    sp.add_argument("--options", metavar="FILE.json", help="the stream's options (ident.options.StreamOptions)")
    sp.add_argument("what", nargs=argparse.REMAINDER, help="LOG.csv, or an acv-sim command and its arguments")
    a = sp.parse_args(argv)
    if not a.what:
        sp.error("give a trial log (LOG.csv) or an acv-sim command (e.g. zigzag 15)")
    from .triallog import TrialLogError, read_trial_log
    if a.what[0].endswith(".csv") and len(a.what) == 1:
        path = Path(a.what[0])
    else:
        path = Path(tempfile.mkdtemp(prefix="acv-stream-")) / "trial.csv"
        if main([*a.what, "--out", str(path)]) != 0:
            return 1
    try:
        log = read_trial_log(path.read_bytes(), name=path.name)
    except (OSError, TrialLogError) as e:
        sp.error(f"{path}: {e}")
    options = json.loads(Path(a.options).read_text()) if a.options else {}
    if "control_delay_s" not in options and "model" in (log.meta or {}) and (log.meta or {}).get("dt"):
        options["control_delay_s"] = 0.5 * float(log.meta["dt"])   # as ident.ekf.trial_delay: a stream has no meta
    try:
        from ident.stream_client import stream_log
    except ImportError as e:
        print(f"acv-sim stream: needs the identification package and websockets ({e})", file=sys.stderr)
        return 1
    url = a.url.replace("http://", "ws://").replace("https://", "wss://")
    est = {}

    def show(m):
        if m["type"] == "estimate" and m.get("t_s") is not None:
            n = sum(c["status"] == "identified" for c in m["coefficients"].values())
            print(f"t={m['t_s']:7.1f} s  {n}/{len(m['coefficients'])} coefficients identified", flush=True)
            est.update(m)
        elif m["type"] == "error":
            print(f"error: {m.get('detail')}", file=sys.stderr, flush=True)

    out = stream_log(url, a.token, log, speed=a.speed, name=a.name or path.stem, options=options, on_message=show)
    print(f"stream {out['started']['stream_id']}: trial {out['started']['trial_id']}, {len(log.t)} samples, "
          f"{out['estimates']} estimates, {len(out['errors'])} errors")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["stream"]:
        return stream_main(argv[1:])
    p = build_parser()
    a = p.parse_args(argv)
    sp = p.subcommand_parsers[a.command]     # its errors name the subcommand
    if a.out is not None:
        out = Path(a.out)
        if out.is_dir() or not out.parent.exists():
            sp.error(f"--out {a.out}: not a file in an existing folder")
    if a.speed_kn > MAX_SPEED_KN:
        sp.error(f"--speed-kn {a.speed_kn:g}: at most {MAX_SPEED_KN:g} kn")
    if abs(a.heading_deg) > 360:
        sp.error(f"--heading-deg {a.heading_deg:g}: within [-360, 360] deg")
    log_dt = _log_dt(sp, a)
    model = _load_model(sp, a)
    wind = _wind_scenario(a)
    try:
        traj = _simulate(sp, a, model, wind, log_dt)
    except (ArithmeticError, ValueError) as e:     # diverged, or a parameter set that breaks the model
        print(f"acv-sim: error: the simulation failed: {e}", file=sys.stderr)
        return 1
    noise = NoiseModel.none() if a.noise == "none" else NoiseModel(seed=a.seed)
    meta = {"craft": model.name, "model": a.model, "params": a.params or "",
            "manoeuvre": traj.meta.get("manoeuvre", a.command), "speed_kn": f"{a.speed_kn:g}",
            "heading_deg": f"{a.heading_deg:g}", "seed": a.seed, "noise": noise.describe(),
            "wind": _describe_wind(wind), "dt": f"{a.dt:g}", "log_hz": f"{a.log_hz:g}",
            "command": shlex.join(["acv-sim", *argv])}
    if not meta["params"]:
        del meta["params"]
    truth = TrialLog.from_trajectory(traj, meta)
    logged = noise.apply(truth)
    if a.channel_hz:
        logged = with_channel_rates(logged, a.channel_hz)
        meta["channel_hz"] = ",".join(f"{k}={v:g}" for k, v in a.channel_hz.items())
        logged.meta["channel_hz"] = meta["channel_hz"]
    if a.out is not None:
        try:
            write_trial_log(logged, a.out)
        except OSError as e:
            print(f"acv-sim: error: cannot write {a.out}: {e.strerror or e}", file=sys.stderr)
            return 1
    T = float(truth.t[-1] - truth.t[0])
    text = "\n".join([
        f"{meta['manoeuvre']}: {meta['craft']}, {a.speed_kn:g} kn, wind {meta['wind']}, "
        f"noise {'none' if noise.is_none else 'default'}, {T:g} s, {len(truth)} rows",
        metrics_table(truth, None if noise.is_none else logged),
        f"wrote {a.out}" if a.out is not None else "(no --out: log not written)"])
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:          # acv-sim ... | head
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


if __name__ == "__main__":       # python -m sim.cli
    sys.exit(main())
