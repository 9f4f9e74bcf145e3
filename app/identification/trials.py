"""The trial store: uploaded trial logs, kept by content hash, validated with ``sim.triallog``.

Uploads are parsed in a separate parser process (one, kept alive), never on the event loop nor
in a thread of the server: numpy's parsing holds the GIL and would delay the real-time loop.

A trial's file is ``<data_dir>/trials/<sha256>.csv`` (the original bytes); the uploaded file
name is kept in the database for display only and never used as a path.  An upload is written
to a temporary file in the same directory while it is counted and hashed, fsynced and closed,
validated (the parser hashes the bytes it read: they must be the upload's), renamed into place,
and its row inserted; an upload that fails at any step leaves nothing
behind.  A crash between the rename and the commit of the insert leaves a file without a row, which
``cleanup()`` (run at start) removes together with stale temporary files.

Ids are the first 16 hex digits of the sha256: uploading the same bytes twice gives the same
trial (``commit`` returns the stored record with ``duplicate`` true).
"""
from __future__ import annotations

import asyncio
import hashlib
import json
import multiprocessing as mp
import os
import re
import secrets
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from sim.triallog import MAX_META_CHARS, MAX_META_LINE_CHARS, TrialLog, TrialLogError, read_trial_log

from ..core.store import Store

ID_RE = re.compile(r"^[0-9a-f]{16}$")
TMP_PREFIX = ".upload-"
RECORD_META_CHARS = MAX_META_CHARS + 1024   # the reader's cap and the keys it adds (origin_*, *_reference)
MAX_RECORD_WARNINGS = 80       # warnings in a trial's record (the reader gives at most about 75)
MAX_WARNING_CHARS = 400        # characters of one warning in a record


class TrialTooLarge(ValueError):
    def __init__(self, limit: int):
        super().__init__(f"the file is larger than the upload limit of {limit} bytes")
        self.limit = limit


def summary(log: TrialLog) -> dict:
    """rows, duration_s, channels, samples (per channel), warnings, meta of a parsed log (JSON-able)."""
    t = log.t
    return {"rows": int(len(t)), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
            "channels": list(log.channels), "samples": log.sample_counts(),
            "warnings": [str(w) for w in log.warnings],
            "meta": {str(k): (v if isinstance(v, (str, int, float, bool)) or v is None else str(v))
                     for k, v in (log.meta or {}).items()}}


def bounded_record(meta: dict, warnings: list) -> tuple[dict, list]:
    """A record's meta and warnings within the reader's caps (rows stored before the caps may hold
    megabytes): a value cut to its metadata line's cap, keys beyond the total cap left out, at
    most MAX_RECORD_WARNINGS warnings of MAX_WARNING_CHARS; a warning says so (the file keeps
    every byte).  What the reader accepted is returned unchanged."""
    out, total, cut = {}, 0, False
    for k, v in meta.items():
        room = MAX_META_LINE_CHARS - 2 - len(k)          # at least '#' and ':' around key and value
        if isinstance(v, str) and len(v) > room:
            v, cut = v[:max(room, 0)] + "...", True
        total += len(k) + len(str(v)) + 2
        if room < 0 or total > RECORD_META_CHARS:
            cut = True
            break
        out[k] = v
    shown = [w if len(w) <= MAX_WARNING_CHARS else w[:MAX_WARNING_CHARS] + "..."
             for w in warnings[:MAX_RECORD_WARNINGS]]
    if cut or shown != list(warnings):
        shown.append(f"metadata or warnings shortened: this trial was stored before the size caps "
                     f"({len(meta)} metadata keys, {len(warnings)} warnings); its file keeps them all")
    return out, shown


def parse_file(path: str, name: str) -> dict:
    """Read and validate a trial log (runs in the parser process): {"summary": ...} or
    {"error": {reason, row, column}}, with "sha256" and "size" of the bytes it read (the caller
    checks they are the bytes it stores)."""
    data = Path(path).read_bytes()
    out = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    try:
        log = read_trial_log(data, name=name)
    except TrialLogError as e:
        return {**out, "error": {"reason": e.reason, "row": e.row, "column": e.column}}
    return {**out, "summary": summary(log)}


def error_detail(e: TrialLogError) -> dict:
    """The 422 body of a file the reader refused: what, and the line and column where."""
    return {"detail": str(e), "reason": getattr(e, "reason", str(e)), "row": e.row, "column": e.column}


def display_name(name: str | None) -> str:
    """A safe display form of an uploaded file name (no directories, no control characters)."""
    base = (name or "upload.csv").replace("\\", "/").rsplit("/", 1)[-1]
    base = "".join(ch for ch in base if ch.isprintable() and ch not in "<>\"'`")[:100].strip()
    return base or "upload.csv"


class TrialUpload:
    """A temporary file being written: ``write(chunk)`` counts against ``limit`` and hashes."""

    def __init__(self, directory: Path, limit: int):
        self.dir, self.limit = directory, int(limit)
        self.path = directory / f"{TMP_PREFIX}{secrets.token_hex(8)}"
        self._f = open(self.path, "xb")
        self.size = 0
        self._h = hashlib.sha256()

    def write(self, chunk: bytes) -> None:
        if self._f.closed:
            raise RuntimeError("the upload is finished: nothing can be added after it was validated")
        self.size += len(chunk)
        if self.size > self.limit:
            raise TrialTooLarge(self.limit)
        self._h.update(chunk)
        self._f.write(chunk)

    @property
    def sha256(self) -> str:
        return self._h.hexdigest()

    def finish(self) -> None:
        """Flush, fsync and close (the bytes are on disk before they are validated and renamed;
        nothing can be written after).  A second call does nothing."""
        if self._f.closed:
            return
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()

    def discard(self) -> None:
        try:
            self._f.close()
        except OSError:
            pass
        self.path.unlink(missing_ok=True)


class TrialStore:
    def __init__(self, store: Store, data_dir: Path):
        self.store = store
        self.dir = Path(data_dir) / "trials"
        self.dir.mkdir(parents=True, exist_ok=True)
        self._pool: ProcessPoolExecutor | None = None
        self._pool_lock = threading.Lock()

    # -- files ----------------------------------------------------------------------------
    def file_path(self, rec: dict) -> Path:
        return self.dir / f"{rec['sha256']}.csv"

    def new_upload(self, limit: int) -> TrialUpload:
        return TrialUpload(self.dir, limit)

    def cleanup(self) -> int:
        """Remove temporary uploads and files without a database row; returns how many."""
        known = {r["sha256"] for r in self.store.query("SELECT sha256 FROM trials")}
        n = 0
        for p in self.dir.iterdir():
            stale = p.name.startswith(TMP_PREFIX) or (p.suffix == ".csv" and p.stem not in known)
            if stale and p.is_file():
                p.unlink(missing_ok=True)
                n += 1
        return n

    # -- records --------------------------------------------------------------------------
    @staticmethod
    def _out(r: dict) -> dict:
        meta, warnings = bounded_record(json.loads(r["meta_json"]), json.loads(r["warnings_json"]))
        return {"id": r["id"], "filename": r["filename"], "size_bytes": r["size_bytes"], "rows": r["rows"],
                "duration_s": r["duration_s"], "channels": json.loads(r["channels_json"]),
                "samples": json.loads(r.get("samples_json") or "{}"),
                "warnings": warnings, "meta": meta,
                "sha256": r["sha256"], "created_at": r["created_at"]}

    def get(self, trial_id: str) -> dict | None:
        if not ID_RE.match(trial_id or ""):
            return None
        r = self.store.one("SELECT * FROM trials WHERE id = ?", (trial_id,))
        return self._out(r) if r else None

    def list(self, limit: int = -1, offset: int = 0) -> list[dict]:
        """The stored trials, oldest first (``limit`` -1: all)."""
        return [self._out(r) for r in self.store.query("SELECT * FROM trials ORDER BY created_at, id "
                                                       "LIMIT ? OFFSET ?", (limit, offset))]

    def count(self) -> int:
        return int(self.store.one("SELECT COUNT(*) AS n FROM trials")["n"])

    def _parser(self) -> ProcessPoolExecutor:
        with self._pool_lock:
            if self._pool is None:
                from ..core.children import watch_parent_thread
                self._pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"),
                                                 initializer=watch_parent_thread, initargs=(os.getpid(),))
            return self._pool

    async def validate(self, upload: TrialUpload, filename: str) -> dict:
        """Finish the upload (flushed, fsynced, closed), then parse the file in the parser process
        (numpy parsing holds the GIL, so it stays out of the server process and the real-time
        thread).  Returns the summary; raises TrialLogError (rebuilt from the parser's answer), or
        RuntimeError when the parser died or read other bytes than the upload's."""
        await asyncio.to_thread(upload.finish)
        loop = asyncio.get_running_loop()
        try:
            out = await loop.run_in_executor(self._parser(), parse_file, str(upload.path), filename)
        except BrokenProcessPool:
            with self._pool_lock:
                self._pool = None
            raise RuntimeError("the trial-log parser process died; try the upload again") from None
        if (out["sha256"], out["size"]) != (upload.sha256, upload.size):
            raise RuntimeError(f"the parser read {out['size']} bytes, the upload has {upload.size} "
                               "(or other bytes); try the upload again")
        if "error" in out:
            e = out["error"]
            raise TrialLogError(e["reason"], e["row"], e["column"], name=filename)
        return out["summary"]

    def close(self) -> None:
        with self._pool_lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def commit(self, upload: TrialUpload, filename: str, s: dict) -> dict:
        """Move a validated upload into place and insert its row (blocking: call it in a thread).
        Returns the record, with ``duplicate`` true when the same bytes were stored before."""
        upload.finish()
        sha = upload.sha256
        tid = sha[:16]
        existing = self.get(tid)
        if existing is not None and existing["sha256"] == sha and self.file_path(existing).exists():
            upload.discard()
            return {**existing, "duplicate": True}
        final = self.dir / f"{sha}.csv"
        try:
            with self.store.transaction() as db:
                db.execute("DELETE FROM trials WHERE id = ?", (tid,))   # a row whose file was lost
                db.execute("INSERT INTO trials (id, sha256, filename, size_bytes, rows, duration_s, "
                           "channels_json, samples_json, warnings_json, meta_json, created_at) "
                           "VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                           (tid, sha, filename, upload.size, s["rows"], s["duration_s"],
                            json.dumps(s["channels"]), json.dumps(s.get("samples", {})), json.dumps(s["warnings"]),
                            json.dumps(s["meta"]), time.time()))
                os.replace(upload.path, final)       # inside the transaction: no row without its file
                _fsync_dir(self.dir)
        except BaseException:
            upload.discard()
            if self.get(tid) is None:                # rolled back: the renamed file goes too
                final.unlink(missing_ok=True)
            raise
        return {**self.get(tid), "duplicate": False}

    def delete(self, trial_id: str) -> bool:
        rec = self.get(trial_id)
        if rec is None:
            return False
        with self.store.transaction() as db:
            db.execute("DELETE FROM trials WHERE id = ?", (trial_id,))
            self.file_path(rec).unlink(missing_ok=True)
        return True


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
