"""Stored models: the default model file, and every model an identification job made.

``<data_dir>/models/<id>/`` holds ``model.json`` (the model file ``sim.modelfile`` loads, with
its provenance), ``result.json`` (``IdentificationResult.to_dict()``), ``report.md``,
``report.json`` and ``figures/*.png`` (``ident.report.write_report``).  The worker writes them
into ``.tmp-<id>`` and renames the directory, and the job monitor inserts the row in the same
transaction that marks the job done; directories without a row are removed at start.

The id "default" is always present: ``sim/data/default_mmg.json``, with no report.
``resolver()`` gives app/training/sessions.py the models by id (one shared object per id, so the sessions
of one model step together).
"""
from __future__ import annotations

import html
import json
import re
import shutil
import threading
import time
from pathlib import Path

from sim.modelfile import DEFAULT_MODEL_PATH, ModelFileError, load_model

from ..training.sessions import DEFAULT_MODEL_ID, UnknownModel
from ..core.store import Store

ID_RE = re.compile(r"^m-[0-9a-f]{12}$")
FIGURE_RE = re.compile(r"^[A-Za-z0-9_.-]+\.png$")


def _advice_brief(adv) -> dict | None:
    """The report's experiment advice, short: its summary and the candidates in rank order."""
    if not isinstance(adv, dict):
        return None
    return {"summary": adv.get("summary"),
            "candidates": [{"name": c.get("name"), "improved": c.get("improved"), "changed": c.get("changed")}
                           for c in adv.get("candidates", [])]}


class ModelStore:
    def __init__(self, store: Store, data_dir: Path):
        self.store = store
        self.dir = Path(data_dir) / "models"
        self.dir.mkdir(parents=True, exist_ok=True)
        self._cache: dict[str, object] = {}
        self._lock = threading.Lock()

    # -- records --------------------------------------------------------------------------
    @staticmethod
    def insert(db, model_id: str, name: str, job_id: str | None, method: str | None, trial_ids: list,
               summary: dict) -> None:
        """Insert a model row with ``db`` (inside the caller's transaction)."""
        db.execute("INSERT INTO models (id, name, job_id, method, trial_ids_json, summary_json, created_at) "
                   "VALUES (?, ?, ?, ?, ?, ?, ?)",
                   (model_id, name, job_id, method, json.dumps(trial_ids), json.dumps(summary), time.time()))

    def cleanup(self) -> int:
        known = {r["id"] for r in self.store.query("SELECT id FROM models")}
        n = 0
        for p in self.dir.iterdir():
            if p.is_dir() and (p.name.startswith(".tmp-") or p.name not in known):
                shutil.rmtree(p, ignore_errors=True)
                n += 1
        return n

    def _default(self) -> dict:
        d = json.loads(DEFAULT_MODEL_PATH.read_text())
        return {"id": DEFAULT_MODEL_ID, "name": d.get("name", "default"), "source": "default",
                "structure": d.get("structure"), "job_id": None, "method": None, "trial_ids": [],
                "summary": {"provenance": d.get("provenance", {})}, "created_at": None, "has_report": False}

    def _out(self, r: dict) -> dict:
        return {"id": r["id"], "name": r["name"], "source": "identified", "job_id": r["job_id"],
                "method": r["method"], "trial_ids": json.loads(r["trial_ids_json"]),
                "summary": json.loads(r["summary_json"]), "created_at": r["created_at"],
                "has_report": (self.dir / r["id"] / "report.md").exists()}

    def list(self) -> list[dict]:
        rows = self.store.query("SELECT * FROM models ORDER BY created_at, id")
        return [self._default()] + [self._out(r) for r in rows]

    def get(self, model_id: str) -> dict | None:
        if model_id == DEFAULT_MODEL_ID:
            return self._default()
        if not ID_RE.match(model_id or ""):
            return None
        r = self.store.one("SELECT * FROM models WHERE id = ?", (model_id,))
        return self._out(r) if r else None

    # -- files ----------------------------------------------------------------------------
    def model_path(self, model_id: str) -> Path | None:
        if model_id == DEFAULT_MODEL_ID:
            return DEFAULT_MODEL_PATH
        if self.get(model_id) is None:
            return None
        p = self.dir / model_id / "model.json"
        return p if p.is_file() else None

    def model_file(self, model_id: str) -> dict | None:
        p = self.model_path(model_id)
        return json.loads(p.read_text()) if p else None

    def figure_path(self, model_id: str, name: str) -> Path | None:
        if self.get(model_id) is None or not FIGURE_RE.match(name or ""):
            return None
        p = self.dir / model_id / "figures" / name
        return p if p.is_file() else None

    def report(self, model_id: str, figure_url) -> dict | None:
        """The report of an identified model: coefficient rows (estimate and std from the result,
        status from the report), figures (URLs from ``figure_url(name)``), markdown, HTML.
        None for an unknown id or a model without a report (the default model)."""
        if model_id == DEFAULT_MODEL_ID or self.get(model_id) is None:
            return None
        d = self.dir / model_id
        try:
            md = (d / "report.md").read_text()
            rep = json.loads((d / "report.json").read_text())
            res = json.loads((d / "result.json").read_text())
        except (OSError, json.JSONDecodeError):
            return None
        status = {r["name"]: r for r in rep.get("coefficients", [])}
        rows = []
        for t in res.get("table", []):
            s = status.get(t["name"], {})
            st = s.get("status", "fixed" if not t.get("free") else "unknown")
            rows.append({"name": t["name"], "unit": s.get("unit"), "free": t.get("free"),
                         "estimate": t.get("estimate"), "std": t.get("std"), "prior_std": t.get("prior_std"),
                         "base": t.get("base"), "status": st, "identified": st == "identified",
                         "posterior_over_prior": s.get("posterior_over_prior")})
        figures = []
        for f in rep.get("figures", []):
            name = Path(f).name
            if FIGURE_RE.match(name) and (d / "figures" / name).is_file():
                figures.append({"name": name, "url": figure_url(name)})
        v = rep.get("validation")
        validation = None if not v else {"held_out": v.get("held_out"),
                                         "trials": [t.get("name") for t in v.get("trials", [])]}
        return {"model_id": model_id, "method": rep.get("method"), "counts": rep.get("counts"),
                "warnings": rep.get("warnings", []), "coefficients": rows, "validation": validation,
                "trials": [{k: t.get(k) for k in ("name", "samples", "duration_s", "channels", "channel_samples")}
                           for t in rep.get("trials", [])],
                "advice": _advice_brief(rep.get("advice")),
                "combinations": rep.get("combinations", []), "figures": figures, "markdown": md,
                "online": rep.get("online"),                 # a live stream's estimate against this one
                "html": markdown_to_html(md, lambda src: figure_url(Path(src).name))}

    # -- the sessions' model resolver -----------------------------------------------------
    def resolver(self):
        """model_id or None -> (model_id, model); UnknownModel for an id not stored."""

        def resolve(model_id: str | None):
            mid = model_id or DEFAULT_MODEL_ID
            with self._lock:
                if mid in self._cache:
                    return mid, self._cache[mid]
            p = self.model_path(mid)
            if p is None:
                raise UnknownModel(f"unknown model_id {model_id!r} (GET /api/models lists the stored models)")
            try:
                model = load_model(p)
            except (OSError, ModelFileError) as e:
                raise UnknownModel(f"model {mid!r} cannot be loaded: {e}") from e
            with self._lock:
                return mid, self._cache.setdefault(mid, model)

        return resolve


# -- a small markdown renderer for the reports (headings, paragraphs, lists, tables, images) --
_IMG = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")


def _inline(text: str, image_url) -> str:
    out, pos = [], 0
    for m in _IMG.finditer(text):
        out.append(_fmt(text[pos:m.start()]))
        out.append(f'<img alt="{html.escape(m.group(1))}" src="{html.escape(image_url(m.group(2)))}">')
        pos = m.end()
    out.append(_fmt(text[pos:]))
    return "".join(out)


def _fmt(text: str) -> str:
    t = html.escape(text)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", t)


def markdown_to_html(md: str, image_url=lambda s: s) -> str:
    """HTML of the markdown ``ident.report`` writes (escaped; images through ``image_url``)."""
    out, lines, i = [], md.splitlines(), 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = min(6, len(line) - len(line.lstrip("#")))
            out.append(f"<h{level}>{_inline(line[level:].strip(), image_url)}</h{level}>")
            i += 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            body = [r for r in rows[1:] if not all(set(c) <= set(":-") and c for c in r)]
            out.append("<table><thead><tr>" + "".join(f"<th>{_inline(c, image_url)}</th>" for c in rows[0])
                       + "</tr></thead><tbody>" + "".join(
                           "<tr>" + "".join(f"<td>{_inline(c, image_url)}</td>" for c in r) + "</tr>" for r in body)
                       + "</tbody></table>")
        elif line.lstrip().startswith(("- ", "* ")):
            items = []
            while i < len(lines) and lines[i].lstrip().startswith(("- ", "* ")):
                items.append(f"<li>{_inline(lines[i].lstrip()[2:], image_url)}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
        elif not line.strip():
            i += 1
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not lines[i].startswith(("#", "|", "- ", "* ")):
                para.append(lines[i])
                i += 1
            out.append(f"<p>{_inline(' '.join(para), image_url)}</p>")
    return "\n".join(out)
