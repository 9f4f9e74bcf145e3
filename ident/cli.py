"""acv-ident: identify an MMG model from trial logs, and validate it on held-out logs.

    acv-ident fit trial1.csv trial2.csv ... [--method ekf|ls|oe] [--out model.json]
              [--report report.md] [--held-out held_out1.csv ...] [--advice] [--base model.json]
              [--free X_Hu,Y_Hv,...]
              [--options options.json] [--no-progress]
    acv-ident validate model.json held_out1.csv ... [--truth truth.json] [--json out.json]
    acv-ident export-fmu model.json -o craft.fmu [--sources-only]

The model file written by ``fit`` is a sim model file (sim.modelfile): the simulator and the
service load it.  Exit status: 0 done, 1 bad input or identification error, 130 interrupted.
"""
from __future__ import annotations

import os

# One BLAS thread unless the environment says otherwise (set before numpy loads): the matrices
# here have at most a few dozen columns, where threads gain nothing and, on a machine whose cores
# are busy, make every product wait for a core (measured: the identifiability analysis 10x slower
# with two threads under load, docs/benchmarks.md, ident-issue14).
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from sim.modelfile import ModelFileError, load_model  # noqa: E402
from sim.triallog import TrialLogError, read_trial_log  # noqa: E402

from .errors import Cancelled, IdentificationError  # noqa: E402


PLAIN_MIN_GAP_S = 2.0       # not a terminal: at most one progress line this often (a new stage) ...
PLAIN_INTERVAL_S = 10.0     # ... and one at least this often while the stage goes on


class TerminalProgress:
    """Progress on ``stream`` (default stderr).  On a terminal: a one-line bar redrawn with
    carriage returns.  Not a terminal (``acv-ident fit ... > log 2>&1``, a pipe): plain lines,
    one at a stage change (a new message) at most every PLAIN_MIN_GAP_S, one every
    PLAIN_INTERVAL_S while a stage lasts, the first and the last.  ``tty`` overrides the
    detection (``stream.isatty()``); ``clock`` is for tests."""

    def __init__(self, stream=None, width: int = 30, enabled: bool = True, tty: bool | None = None,
                 clock=time.perf_counter):
        self.stream = stream if stream is not None else sys.stderr
        self.width, self.enabled, self.clock = width, enabled, clock
        if tty is None:
            try:
                tty = bool(self.stream.isatty())
            except (AttributeError, ValueError):
                tty = False
        self.tty = tty
        self.t0 = clock()
        self.last = ""
        self.key = None
        self.plain_t = None          # plain lines: when the last was written, its message, the one pending
        self.plain_msg = None
        self.pending = None

    def __call__(self, fraction: float, message: str):
        if not self.enabled:
            return
        if not self.tty:
            return self._plain(fraction, message)
        key = (int(fraction * 100), message)          # redraw on a new percent or message
        if key == self.key:
            return
        self.key = key
        n = int(round(fraction * self.width))
        line = (f"\r[{'#' * n}{'.' * (self.width - n)}] {100 * fraction:5.1f}% "
                f"{self.clock() - self.t0:6.1f} s  {message[:60]:<60}")
        if line != self.last:
            self.stream.write(line)
            self.stream.flush()
            self.last = line

    def _plain(self, fraction: float, message: str):
        now = self.clock()
        since = None if self.plain_t is None else now - self.plain_t
        # (reaching 100 % is not a reason of its own: the stages now reach it just before the
        # final message, which close() writes, so two lines came out at the same moment)
        due = (since is None or since >= PLAIN_INTERVAL_S
               or (message != self.plain_msg and since >= PLAIN_MIN_GAP_S))
        if not due:
            self.pending = (fraction, message, now)
            return
        self._write_plain(fraction, message, now)

    def _write_plain(self, fraction, message, now):
        self.stream.write(f"[{100 * fraction:5.1f}%] {now - self.t0:6.1f} s  {message}\n")
        self.stream.flush()
        self.plain_t, self.plain_msg, self.pending = now, message, None
        self.last = message

    def close(self):
        if not self.enabled:
            return
        if not self.tty:
            if self.pending is not None:        # the last state, if it was not written
                self._write_plain(*self.pending)
            return
        if self.last:
            self.stream.write("\n")
            self.stream.flush()


def _read_logs(paths):
    logs = []
    for p in paths:
        try:
            lg = read_trial_log(Path(p), name=str(p))
        except FileNotFoundError:
            raise SystemExit(f"acv-ident: {p}: no such file") from None
        lg.meta.setdefault("name", Path(p).stem)
        logs.append(lg)
    return logs


def cmd_fit(a) -> int:
    from .api import identify
    from .options import IdentifyOptions
    logs = _read_logs(a.trials)
    held_out = _read_logs(a.held_out or [])
    if held_out and not a.report:
        raise SystemExit("acv-ident: --held-out needs --report (the validation goes into the report)")
    if a.advice and not a.report:
        raise SystemExit("acv-ident: --advice needs --report (the advice goes into the report)")
    base = load_model(a.base) if a.base else None
    options = {}
    if a.options:
        options = json.loads(Path(a.options).read_text())
        if not isinstance(options, dict):
            raise SystemExit(f"acv-ident: {a.options}: options must be a JSON object")
    if a.free:
        options["free"] = [s.strip() for s in a.free.split(",") if s.strip()]
    if a.passes:
        options["passes"] = a.passes
    if a.noise:
        options["noise"] = a.noise
    if a.outliers:
        options["outliers"] = a.outliers
    if a.calibrate:
        options["calibrate"] = [c.strip() for c in a.calibrate.split(",") if c.strip()]
    options = IdentifyOptions.from_any(options).check_method(a.method)   # before anything runs: the one schema
    bar = TerminalProgress(enabled=not a.no_progress)
    try:
        result = identify(logs, method=a.method, options=options, progress=bar, base_model=base)
    finally:
        bar.close()
    d = result.to_model_file(name=a.name)
    out = Path(a.out)
    out.write_text(json.dumps(d, indent=2) + "\n")
    print(f"acv-ident: wrote {out} ({result.method}, {len(result.free)} free coefficients, "
          f"{result.elapsed_s:.1f} s)")
    for w in result.warnings:
        print(f"  warning: {w}")
    if a.report:
        try:
            from .report import write_report
        except ImportError:
            print("acv-ident: ident.report is not available; no report written", file=sys.stderr)
            return 1
        validation, figures = None, None
        if held_out:
            from .validate import validate
            validation = validate(result.model, held_out)
            validation["held_out"] = True
            figures = Path(a.report).with_name(Path(a.report).stem + "_figures")
        advice = None
        if a.advice:
            from .advice import advise_result
            print("acv-ident: experiment advice (each candidate trial flown with the identified model) ...")
            advice = advise_result(result, logs)
            print(f"  {advice['summary']}")
        write_report(result, a.report, out_json=a.report_json, figures_dir=figures, validation=validation,
                     advice=advice)
        print(f"acv-ident: wrote {a.report}" + (f" (validation on {len(held_out)} held-out trial(s), "
                                                 f"figures in {figures})" if held_out else ""))
    return 0


def cmd_validate(a) -> int:
    try:
        from .validate import validate
    except ImportError:
        print("acv-ident: ident.validate is not available", file=sys.stderr)
        return 1
    model = load_model(a.model)
    logs = _read_logs(a.held_out)
    truth = load_model(a.truth) if a.truth else None
    out = validate(model, logs, truth=truth)
    text = json.dumps(out, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    if a.json:
        Path(a.json).write_text(text + "\n")
        print(f"acv-ident: wrote {a.json}")
    else:
        print(text)
    return 0


def cmd_export_fmu(a) -> int:
    from .fmu import CompilerError, FMUExportError, export_fmu
    try:
        d = json.loads(Path(a.model).read_text())
    except json.JSONDecodeError as e:
        raise ModelFileError(f"{a.model}: not valid JSON ({e})") from e
    except OSError as e:
        raise ModelFileError(f"{a.model}: cannot read the model file ({e.strerror or e})") from e
    try:
        n = export_fmu(d, a.out, sources_only=a.sources_only)
    except (FMUExportError, CompilerError) as e:
        print(f"acv-ident: error: {a.model}: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"acv-ident: error: cannot write {a.out} ({e.strerror or e})", file=sys.stderr)
        return 1
    what = "C sources only, no binary" if a.sources_only else "linux64 binary and C sources"
    print(f"acv-ident: wrote {a.out} ({n} bytes; FMI 2.0 co-simulation, {what})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="acv-ident", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    f = sub.add_parser("fit", help="identify an MMG model from trial logs (CSV)")
    f.add_argument("trials", nargs="+", help="trial log CSV files (docs/trial-log-format.md)")
    f.add_argument("--method", choices=("ekf", "ls", "oe"), default="ekf")
    f.add_argument("--out", default="model.json", help="model file to write (sim.modelfile format)")
    f.add_argument("--report", help="identification report (markdown) to write")
    f.add_argument("--report-json", help="the report's JSON twin")
    f.add_argument("--held-out", nargs="+", metavar="CSV",
                   help="trial logs not fitted, on which the report validates the identified model "
                        "(figures in <report>_figures/); needs --report")
    f.add_argument("--advice", action="store_true",
                   help="experiment advice in the report: which extra trial (turning circles in wind, "
                        "a crosswind zig-zag, an identification input with pitch changes) would inform "
                        "most of what these trials leave undetermined; needs --report")
    f.add_argument("--base", help="base model file: structure, constants, initial guess (default: sim's)")
    f.add_argument("--free", help="comma-separated coefficient names to estimate (default: all)")
    f.add_argument("--passes", type=int, help="EKF passes per stage")
    f.add_argument("--noise", choices=("given", "estimate"),
                   help="measurement noise: 'given' (options meas_std, else the defaults) or 'estimate' "
                        "(from the logs; ident.noise)")
    f.add_argument("--outliers", choices=("reject", "keep"),
                   help="samples far from what their neighbours say (a GNSS jump): 'reject' (default: left "
                        "out, listed in the warnings; ident.outliers) or 'keep'")
    f.add_argument("--calibrate", metavar="PARAMS",
                   help="with --method oe: sensor parameters fitted with the coefficients, comma-separated: "
                        "gnss_offset (the antenna's place, when the logs do not say), heading_bias (a compass error)")
    f.add_argument("--options", help="JSON file of identify options (ident.options.IdentifyOptions)")
    f.add_argument("--name", help="name of the identified model")
    f.add_argument("--no-progress", action="store_true", help="no progress bar")
    f.set_defaults(func=cmd_fit)
    v = sub.add_parser("validate", help="re-simulate held-out logs with a model and compare")
    v.add_argument("model", help="model file")
    v.add_argument("held_out", nargs="+", help="held-out trial log CSV files")
    v.add_argument("--truth", help="model file of the truth (synthetic trials)")
    v.add_argument("--json", help="write the validation as JSON here instead of printing it")
    v.set_defaults(func=cmd_validate)
    e = sub.add_parser("export-fmu", help="export an MMG model file as an FMI 2.0 co-simulation FMU (README)")
    e.add_argument("model", help="model file (sim.modelfile format, an MMG structure)")
    e.add_argument("-o", "--out", default="craft.fmu", help="the FMU to write (default craft.fmu)")
    e.add_argument("--sources-only", action="store_true",
                   help="ship the C sources without the linux64 binary (no C compiler needed)")
    e.set_defaults(func=cmd_export_fmu)
    return p


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return a.func(a)
    except (IdentificationError, TrialLogError, ModelFileError, ValueError) as e:
        print(f"acv-ident: error: {e}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Cancelled):
        print("acv-ident: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
