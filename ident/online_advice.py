"""Which manoeuvre next, during a live stream: ident.advice on the trial so far.

``stream_advice(model, theta, free, prior_std, meas_std, csv_bytes)`` reads the stream's trial
file as stored so far (up to its last complete line), takes the current online estimate as the
model, and asks ``ident.advice.advise`` which candidate trial would inform the coefficients the
trial leaves confounded.  It costs seconds (the candidates are flown and their sensitivities
computed), so it runs in a worker process (app.identification.telemetry's advisor), every few
seconds, never per sample and never on the event loop.  Pure apart from reading the bytes given.
"""
from __future__ import annotations

MAX_POINTS = 3000                 # sensitivity points of the trial so far (stride grows with it)


def complete_lines(data: bytes) -> bytes:
    """The bytes up to and including the last newline (a line being written is left out)."""
    k = data.rfind(b"\n")
    return data[:k + 1] if k >= 0 else b""


def stream_advice(model, theta, free, prior_std: dict, meas_std: dict, csv_bytes: bytes, name: str = "stream") -> dict:
    """{"summary", "best" (the candidate's name or None), "t_s" (the trial's last time),
    "samples"} -- or {"error"} when the trial cannot be read yet."""
    from sim.triallog import TrialLogError, read_trial_log
    from .advice import advise
    from .options import DEFAULT_MEAS_STD
    try:
        log = read_trial_log(complete_lines(csv_bytes), name=name)
    except TrialLogError as e:
        return {"error": f"the trial so far cannot be read: {e}"}
    n = len(log.t)
    stride = max(2, n // MAX_POINTS)
    est = model.with_coefficients(theta, name="online estimate")
    a = advise(est, [log], list(free), dict(prior_std), noise_std={**DEFAULT_MEAS_STD, **(meas_std or {})},
               stride=stride)
    best = a["candidates"][0]["name"] if a.get("candidates") else None
    return {"summary": a["summary"], "best": best, "t_s": float(log.t[-1]), "samples": n,
            "demonstration": a.get("demonstration")}
