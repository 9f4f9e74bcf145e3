"""Telemetry streams: a data logger's samples in, stored as a trial as they arrive, the EKF on them
in a worker process, estimates out.

``TelemetryHub(store, trials, models, settings)``: ``open(name, base_model_id, options, columns)``
makes a stream (its trial row and file first), ``add(stream, rows)`` appends checked rows to the
file and hands them to the stream's filter process, ``end(stream, reason)`` closes the file,
completes the trial's row and stops the filter after its last estimate, ``freeze(stream_id)``
stores the current estimate as a model, ``list()`` / ``get()`` the streams with their state.

The trial: ``<data_dir>/trials/stream-<trial_id>.csv``, a trial log (docs/trial-log-format.md)
whose header is written at the start and each accepted sample appended (flushed) as it arrives,
so a closed or broken connection leaves a complete trial up to its last sample; its row (id 16
hex digits, ``sha256`` column ``stream-<trial_id>``: the file's stem, the file grows) gets its
rows, duration and channels at the end.  The batch path (jobs, GET /api/trials) reads it as any.

The filter: one ``multiprocessing`` process ('spawn') per stream, ``filter_worker``, running
ident.online.OnlineIdentifier (ident.ekf.TrialFilter with the compiled kernel): rows go to it
through a pipe from a sender thread (never blocking the event loop), estimates come back through
the pipe, read on the event loop when it is readable (``loop.add_reader``) -- at least one a
second of stream time.  Nothing of the filter runs on the event loop or the physics loop.
Bounds: TelemetryLimits (streams, samples per stream, rows per message, message size and rate).
"""
from __future__ import annotations

import asyncio
import json
import logging
import multiprocessing as mp
import os
import queue
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("acv.telemetry")

ESTIMATE_EVERY_S = 1.0           # stream time between estimates
HISTORY = 900                    # estimates kept per stream for the live view (15 min at 1 a second)
TRACK = 3000                     # track points kept per stream (decimated)


@dataclass
class TelemetryLimits:
    max_streams: int = 4                 # running at once (one instructor token)
    max_samples: int = 360_000           # per stream: 10 h at 10 Hz
    max_rows_per_message: int = 1000
    max_message_bytes: int = 512 * 1024
    max_messages_per_s: float = 50.0     # sustained; bursts of twice that
    auth_timeout_s: float = 10.0


def filter_worker(conn, model_dict: dict, options: dict, columns: list, name: str) -> None:
    """The stream's filter process: rows in, estimates out, until ("end",)."""
    from sim.modelfile import model_from_dict
    from ident.online import OnlineIdentifier
    try:
        oi = OnlineIdentifier(model_from_dict(model_dict), options, columns, name=name)
    except Exception as e:  # noqa: BLE001 - said to the client, the stream goes on without a filter
        conn.send(("error", f"the filter cannot start: {e}"))
        conn.send(("done",))
        return
    conn.send(("estimate", oi.estimate()))
    last = None
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg[0] == "rows":
            had_error = oi.error
            for row in msg[1]:
                oi.add(row)
                if oi.t is not None and (last is None or oi.t - last >= ESTIMATE_EVERY_S):
                    last = oi.t
                    conn.send(("estimate", oi.estimate()))
            if oi.error and not had_error:
                conn.send(("error", oi.error))
        elif msg[0] == "end":
            oi.finish()
            conn.send(("estimate", oi.estimate()))
            conn.send(("done",))
            return


@dataclass
class Stream:
    id: str
    trial_id: str
    name: str
    base_model_id: str
    options: dict
    columns: tuple
    path: Path
    created_at: float = field(default_factory=time.time)
    state: str = "running"               # running, ended, broken
    samples: int = 0
    last_t: float | None = None
    first_t: float | None = None
    estimate: dict | None = None
    history: list = field(default_factory=list)
    track: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    filter_error: str | None = None
    frozen: list = field(default_factory=list)
    listeners: list = field(default_factory=list)
    ended_at: float | None = None

    def public(self, full: bool = False) -> dict:
        d = {"stream_id": self.id, "trial_id": self.trial_id, "name": self.name, "state": self.state,
             "base_model_id": self.base_model_id, "samples": self.samples, "t_s": self.last_t,
             "created_at": self.created_at, "ended_at": self.ended_at, "frozen": list(self.frozen),
             "filter_error": self.filter_error}
        if self.estimate:
            d["estimate"] = {k: self.estimate[k] for k in ("t_s", "samples", "coefficients", "innovation")}
        if full:
            d["history"] = [{"t_s": h["t_s"], "coefficients": {n: [c["value"], c["std"]]
                                                                for n, c in h["coefficients"].items()}}
                            for h in self.history]
            d["track"] = self.track
            d["options"] = self.options
            d["errors"] = self.errors[-20:]
        return d


class TelemetryHub:
    def __init__(self, store, trials, models, limits: TelemetryLimits | None = None):
        self.store, self.trials, self.models = store, trials, models
        self.limits = limits or TelemetryLimits()
        self.streams: dict[str, Stream] = {}
        self._procs: dict[str, tuple] = {}
        self._lock = threading.Lock()

    def running(self) -> int:
        return sum(s.state == "running" for s in self.streams.values())

    # -- a stream's life --------------------------------------------------------------------
    def open(self, name: str, base_model_id: str, options: dict, columns: tuple, model_dict: dict) -> Stream:
        sid = "s-" + secrets.token_hex(6)
        tid = secrets.token_hex(8)
        path = self.trials.dir / f"stream-{tid}.csv"
        with open(path, "x", encoding="utf-8") as f:
            f.write("# format: acv-trial-log 1\n")
            f.write(f"# source: telemetry stream {sid}\n")
            f.write(f"# name: {name}\n")
            f.write(f"# base_model: {base_model_id}\n")
            f.write(",".join(columns) + "\n")
        with self.store.transaction() as db:
            db.execute("INSERT INTO trials (id, sha256, filename, size_bytes, rows, duration_s, channels_json, "
                       "samples_json, warnings_json, meta_json, created_at) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                       (tid, f"stream-{tid}", f"{name}.csv", path.stat().st_size, 0, 0.0, json.dumps([]),
                        json.dumps({}), json.dumps([]), json.dumps({"source": f"telemetry stream {sid}"}),
                        time.time()))
        st = Stream(id=sid, trial_id=tid, name=name, base_model_id=base_model_id, options=options,
                    columns=tuple(columns), path=path)
        st._file = open(path, "a", encoding="utf-8")
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=filter_worker, args=(child, model_dict, options, list(columns), name), daemon=True)
        proc.start()
        child.close()
        q: queue.Queue = queue.Queue()
        sender = threading.Thread(target=self._sender, args=(parent, q), daemon=True, name=f"telemetry-{sid}")
        sender.start()
        self._procs[sid] = (proc, parent, q, sender)
        loop = asyncio.get_running_loop()
        loop.add_reader(parent.fileno(), self._readable, st, parent, loop)
        self.streams[sid] = st
        return st

    @staticmethod
    def _sender(conn, q) -> None:
        while True:
            msg = q.get()
            try:
                conn.send(msg)
            except (OSError, EOFError, BrokenPipeError):
                return
            if msg[0] == "end":
                return

    def add(self, st: Stream, rows: list) -> None:
        """Append checked rows (ident.online.parse_sample) to the trial file and the filter."""
        cols = st.columns
        lines = []
        for r in rows:
            lines.append(",".join("" if r[c] is None else repr(r[c]) for c in cols))
            if r.get("x_m") is not None and (not st.track or r["time_s"] - st.track[-1][0] >= 1.0):
                st.track.append((r["time_s"], r["x_m"], r["y_m"]))
                del st.track[:-TRACK]
        st._file.write("\n".join(lines) + "\n")
        st._file.flush()
        if st.first_t is None:
            st.first_t = rows[0]["time_s"]
        st.samples += len(rows)
        st.last_t = rows[-1]["time_s"]
        self._procs[st.id][2].put(("rows", rows))

    def end(self, st: Stream, state: str = "ended") -> None:
        """Close the trial (fsynced; its row completed) and let the filter finish."""
        if st.state != "running":
            return
        st.state, st.ended_at = state, time.time()
        try:
            st._file.flush()
            os.fsync(st._file.fileno())
        finally:
            st._file.close()
        channels = [c for c in ("x", "y", "psi", "u", "v", "r")
                    if any(k in st.columns for k, ch in (("x_m", "x"), ("y_m", "y"), ("heading_deg", "psi"),
                                                          ("u_mps", "u"), ("v_mps", "v"), ("r_degps", "r"))
                           if ch == c)]
        with self.store.transaction() as db:
            db.execute("UPDATE trials SET rows = ?, duration_s = ?, size_bytes = ?, channels_json = ? WHERE id = ?",
                       (st.samples, (st.last_t - st.first_t) if st.samples else 0.0, st.path.stat().st_size,
                        json.dumps(channels), st.trial_id))
        self._procs[st.id][2].put(("end",))

    def _readable(self, st: Stream, conn, loop) -> None:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            loop.remove_reader(conn.fileno())
            return
        kind = msg[0]
        if kind == "estimate":
            st.estimate = msg[1]
            if msg[1].get("t_s") is not None:
                st.history.append(msg[1])
                del st.history[:-HISTORY]
            self._tell(st, {"type": "estimate", **{k: msg[1][k] for k in ("t_s", "coefficients", "innovation")}})
        elif kind == "error":
            st.filter_error = msg[1]
            self._tell(st, {"type": "error", "detail": f"the filter stopped: {msg[1]}"})
        elif kind == "done":
            loop.remove_reader(conn.fileno())
            proc = self._procs[st.id][0]
            proc.join(timeout=0)

    def _tell(self, st: Stream, msg: dict) -> None:
        for q in list(st.listeners):
            try:
                q.put_nowait(msg)
            except asyncio.QueueFull:
                pass

    def shutdown(self) -> None:
        for st in list(self.streams.values()):
            if st.state == "running":
                try:
                    self.end(st, "broken")
                except Exception:  # noqa: BLE001
                    log.exception("stream %s not closed cleanly", st.id)
        for proc, conn, q, _ in self._procs.values():
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.terminate()

    # -- freeze -------------------------------------------------------------------------------
    def freeze(self, st: Stream, base_model) -> str:
        """Store the current estimate as a model (its covariance and the stream and time in the
        provenance): a training session can fly it at once (GET /api/models lists it)."""
        from sim.modelfile import save_model
        est = st.estimate
        if not est or est.get("t_s") is None:
            raise ValueError("no estimate yet: the filter has not had a sample")
        mid = "m-" + secrets.token_hex(6)
        d = self.models.dir / mid
        tmp = self.models.dir / f".tmp-{mid}"
        tmp.mkdir(parents=True)
        model = base_model.with_coefficients(est["theta"], name=f"{st.name} at t={est['t_s']:.1f} s")
        prov = {"method": "online EKF (telemetry stream)", "stream_id": st.id, "trial_id": st.trial_id,
                "t_s": est["t_s"], "samples": est["samples"], "frozen_at": time.time(),
                "base_model_id": st.base_model_id, "free": est["free"], "covariance": est["cov"],
                "coefficients": est["coefficients"]}
        save_model(model, tmp / "model.json", prov)
        os.replace(tmp, d)
        summary = {"method": "online", "free": est["free"], "stream_id": st.id, "t_s": est["t_s"]}
        with self.store.transaction() as db:
            self.models.insert(db, mid, model.name, None, "online", [st.trial_id], summary)
        st.frozen.append({"model_id": mid, "t_s": est["t_s"]})
        return mid
