"""One identification job's work, wherever it runs (a local worker process or a Dask worker).

``run_job(job, send, cancel, out_dir) -> (kind, payload)``: parses the trial files, calls the
identification entry point (``job["function"]``, default ``ident:identify``) with a progress
callback and ``cancel`` (anything with ``is_set()``), re-simulates the held-out trials (else, said
so in the report, the fitted ones) for validation, asks ``ident.advice`` which extra trial would
inform most, and writes the model file, the result and the report into ``out_dir`` (made here;
fsynced).  ``send(kind, payload)`` gets the progress messages ({fraction, message}); the return
value is the outcome: ("done", {model_id, name, summary}), ("failed", {error}) or
("cancelled", {}).  The caller moves ``out_dir`` into the model store (done) or removes it.

``job``: id, method, options, trials [(trial_id, source, filename)] and held_out (the same,
validated on but not fitted; may be empty), function, and the base model as ``base_model_path``
(a path) or ``base_model`` (the model file's JSON object), or neither (the default model).  A
trial's ``source`` is its bytes (what travels to a Dask worker: no shared disk) or a path.
"""
from __future__ import annotations

import json
import math
import os
import re
import time
from pathlib import Path

# Where each stage of a job starts on the progress bar: the fractions of a job's time measured
# by bench/bench_ident_service.py (three trials, one held out; docs/benchmarks.md, ident-service):
# identify() 40 %, the validation 19 %, the experiment advice 19 %, the report and its figures 21 %.
JOB_PROGRESS = {"identify": 0.40, "validation": 0.60, "advice": 0.79}


def model_id_for(job_id: str) -> str:
    return "m-" + job_id[2:]


def load_function(spec: str):
    import importlib
    mod, _, name = spec.partition(":")
    return getattr(importlib.import_module(mod), name)


def trial_bytes(source) -> bytes:
    """A trial's file: its bytes as given, or read from a path."""
    return bytes(source) if isinstance(source, (bytes, bytearray, memoryview)) else Path(source).read_bytes()


def data_error_text(e, job: dict) -> str:
    """An IdentificationError's text with the trial named as uploaded: identify names trial k of
    its list "k:<name in the log's metadata>" (or "trial<k>"); the job knows trial k's file name.
    "trial 'x.csv' (0:zigzag 20/20), t = 12.30 s: the state u=1e+308 left the physical range"."""
    trial = getattr(e, "trial", None)
    m = re.match(r"^(?:(\d+):|trial(\d+)$)", trial or "")
    files = job.get("trials") or []
    if m is None or int(m.group(1) or m.group(2)) >= len(files):
        return str(e)
    k = int(m.group(1) or m.group(2))
    _, _, filename = files[k]
    where = f"trial {filename!r}" + (f" ({trial})" if trial not in (filename, f"{k}:{filename}") else "")
    if getattr(e, "time_s", None) is not None:
        where += f", t = {e.time_s:.2f} s"
    return f"{where}: {getattr(e, 'reason', str(e))}"


def _base_model(job: dict):
    from sim.modelfile import default_model, load_model, model_from_dict
    if job.get("base_model") is not None:
        return model_from_dict(job["base_model"])
    if job.get("base_model_path"):
        return load_model(job["base_model_path"])
    return default_model()


def run_job(job: dict, send, cancel, out_dir: Path) -> tuple[str, dict]:
    """Run one job (see the module's docstring); raises only what the caller must report as an
    internal error (ident.errors.Cancelled is turned into ("cancelled", {}))."""
    from ident.errors import Cancelled, IdentificationError
    from sim.triallog import TrialLogError, read_trial_log
    jid = job["id"]
    last = [0.0, -1.0]

    def progress(fraction, message=""):
        now = time.monotonic()
        f = min(1.0, max(0.0, float(fraction)))
        if now - last[0] >= 0.1 or f >= 1.0 or f - last[1] >= 0.05:
            last[0], last[1] = now, f
            send("progress", {"fraction": JOB_PROGRESS["identify"] * f, "message": str(message)[:300]})

    try:
        try:
            logs = [read_trial_log(trial_bytes(src), name=name) for _, src, name in job["trials"]]
            held_out = [read_trial_log(trial_bytes(src), name=name) for _, src, name in job.get("held_out") or []]
        except (OSError, TrialLogError) as e:
            return "failed", {"error": f"a trial could not be read: {e}"}
        base = _base_model(job)
        fn = load_function(job["function"])
        try:
            result = fn(logs, method=job["method"], options=job["options"], progress=progress,
                        cancel=cancel, base_model=base)
        except IdentificationError as e:
            if isinstance(e, Cancelled):
                raise
            return "failed", {"error": f"identification failed: {data_error_text(e, job)}"}
        bad = [n for n, v in zip(result.names, result.theta) if not math.isfinite(float(v))]
        if bad:
            names = [name for _, _, name in job["trials"]]
            return "failed", {"error": f"identification diverged on trial(s) {names}: non-finite "
                                       f"estimates of {bad}"}
        if cancel.is_set():
            return "cancelled", {}
        send("progress", {"fraction": JOB_PROGRESS["identify"], "message": "validating the model"})
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True)
        name = f"identified {job['method']} {time.strftime('%Y-%m-%d %H:%M', time.gmtime())}"
        model_file = result.to_model_file(name=name)
        (out_dir / "model.json").write_text(json.dumps(model_file, indent=1))
        (out_dir / "result.json").write_text(json.dumps(result.to_dict()))
        validation, notes = None, []
        try:
            from ident.validate import validate
            validation = validate(result.model, held_out or logs)
            validation["held_out"] = bool(held_out)
        except Cancelled:
            raise
        except Exception as e:  # noqa: BLE001 - the model stands; the report says why there is no validation
            notes.append(f"validation failed: {type(e).__name__}: {e}")
        send("progress", {"fraction": JOB_PROGRESS["validation"],
                          "message": "experiment advice (which trial to run next)"})
        advice = None
        try:
            from ident.advice import advise_result
            advice = advise_result(result, logs)
        except Exception as e:  # noqa: BLE001 - the model stands; the report says why there is no advice
            notes.append(f"experiment advice failed: {type(e).__name__}: {e}")
        if cancel.is_set():
            return "cancelled", {}
        send("progress", {"fraction": JOB_PROGRESS["advice"], "message": "writing the report"})
        from ident.report import write_report
        write_report(result, out_dir / "report.md", out_dir / "report.json", out_dir / "figures", validation,
                     advice=advice, title=f"Identification report ({job['method']}, job {jid})", notes=notes,
                     online=job.get("online"))
        for f in [out_dir / "model.json", out_dir / "result.json", out_dir / "report.md", out_dir / "report.json"]:
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if cancel.is_set():
            return "cancelled", {}
        summary = {"method": job["method"], "free": list(result.free), "warnings": list(result.warnings)[:50],
                   "elapsed_s": float(getattr(result, "elapsed_s", 0.0) or 0.0), "notes": notes,
                   "held_out_trial_ids": [tid for tid, _, _ in job.get("held_out") or []]}
        return "done", {"model_id": model_id_for(jid), "name": name, "summary": summary}
    except Cancelled:
        return "cancelled", {}


def internal_error(e: BaseException) -> dict:
    return {"error": f"internal error in the identification worker: {type(e).__name__}: {e}"}
