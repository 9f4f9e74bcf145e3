"""Stream a trial log to a telemetry endpoint (/ws/telemetry, docs/protocol.md) at real time or
faster: the client of ``acv-sim stream`` (a simulated sea trial) and of tests.

Here, not in sim/: sim stays numpy/scipy only; the WebSocket client is ``websockets`` (already a
dependency of the service: uvicorn's WebSocket implementation), imported on use.
"""
from __future__ import annotations

import json
import time

from sim.triallog import TrialLog, trial_log_to_csv

MAX_MESSAGE_BYTES = 60_000       # under the server's 64 KiB a message


def rows_of(log: TrialLog) -> tuple[list, list]:
    """(columns, rows) of a trial log in its trial-log columns (empty cells None)."""
    lines = [ln for ln in trial_log_to_csv(log).splitlines() if ln and not ln.startswith("#")]
    cols = [c.strip() for c in lines[0].split(",")]
    rows = [{c: (float(v) if v != "" else None) for c, v in zip(cols, ln.split(","))} for ln in lines[1:]]
    return cols, rows


def stream_log(url: str, token: str, log: TrialLog, speed: float = 1.0, name: str = "acv-sim stream",
               options: dict | None = None, base_model_id: str | None = None, batch_s: float = 0.1,
               on_message=None, stop=None) -> dict:
    """Send ``log`` sample by sample (a ``samples`` message every ``batch_s`` of wall time) at
    ``speed`` times real time, until its end or ``stop`` (a threading.Event) is set, then
    ``end``; returns {"started", "estimates", "errors", "last"}."""
    from websockets.sync.client import connect
    cols, rows = rows_of(log)
    if "lat_deg" in cols:
        raise ValueError("a stream takes x_m/y_m positions, not lat_deg/lon_deg")
    sep = "&" if "?" in url else "?"
    out = {"estimates": 0, "errors": [], "last": None}
    with connect(f"{url.rstrip('/')}/ws/telemetry{sep}token={token}", max_size=2 ** 22) as ws:
        start = {"type": "start", "name": name, "options": options or {}, "columns": cols}
        if base_model_id:
            start["base_model_id"] = base_model_id
        ws.send(json.dumps(start))
        out["started"] = m = json.loads(ws.recv(timeout=60))
        if m.get("type") != "started":
            raise RuntimeError(f"the server refused the stream: {m.get('detail', m)}")

        def take(m):
            if m["type"] == "estimate":
                out["estimates"] += 1
                out["last"] = m
            elif m["type"] == "error":
                out["errors"].append(m)
            if on_message:
                on_message(m)

        t0, s0, i = time.monotonic(), rows[0]["time_s"], 0
        while i < len(rows) and not (stop is not None and stop.is_set()):
            now = s0 + (time.monotonic() - t0) * speed
            j = i
            while j < len(rows) and rows[j]["time_s"] <= now and j - i < 1000:
                j += 1
            while j > i:                 # messages within the server's 64 KiB (docs/protocol.md)
                k = j
                text = json.dumps({"type": "samples", "rows": rows[i:k]})
                while len(text) > MAX_MESSAGE_BYTES and k - i > 1:
                    k = i + (k - i) // 2
                    text = json.dumps({"type": "samples", "rows": rows[i:k]})
                ws.send(text)
                i = k
            deadline = time.monotonic() + batch_s
            while True:
                try:
                    take(json.loads(ws.recv(timeout=max(0.0, deadline - time.monotonic()))))
                except TimeoutError:
                    break
        ws.send(json.dumps({"type": "end"}))
        try:
            while True:
                take(json.loads(ws.recv(timeout=30)))
        except Exception:  # noqa: BLE001 - the server closes after the last estimate
            pass
    return out
