// Identification page: upload trial logs (drag and drop), see each file's validation, choose the
// method, start a job, follow its progress (server-sent events), read the coefficient table and
// the validation plots, fly the model in a training session.
// URL: /identify?token=<instructor token>  (a trainee token can read results but not upload or start)
"use strict";
(() => {
  const token = ACV.params.get("token");
  const $ = (id) => document.getElementById(id);
  const el = ACV.el;
  const trials = new Map();          // id -> {rec, use: "fit" | "hold" (held out: validated on, not fitted) | "skip"}
  let jobId = null, source = null, modelId = null;

  function log(text) {
    const l = $("log");
    l.textContent = `${new Date().toLocaleTimeString()} ${text}\n` + l.textContent;
  }
  function setStatus(text, ok) {
    $("status").textContent = text;
    $("status").className = "status " + (ok === true ? "ok" : ok === false ? "bad" : "");
  }
  const q = (path) => path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token || "");
  const num = (v) => (typeof v === "number" && isFinite(v)) ? (Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(3) : v.toPrecision(4)) : "–";

  // -- trials ---------------------------------------------------------------------------------
  function trialRow(key, name, cells, cls, message, use) {
    let row = document.querySelector(`tr[data-key="${CSS.escape(key)}"]`);
    const empty = document.querySelector("#trials tr.empty");
    if (empty) empty.remove();
    if (!row) {
      row = el("tr", { "data-key": key });
      $("trials").append(row);
    }
    row.replaceChildren();
    const sel = el("select", { class: "use", title: "fit: identify from it; hold out: validate the model on it, not fitted" },
      el("option", { value: "fit" }, "fit"), el("option", { value: "hold" }, "hold out"), el("option", { value: "skip" }, "–"));
    sel.value = use || "skip"; sel.disabled = use === undefined;
    sel.addEventListener("change", () => { const t = trials.get(key); if (t) t.use = sel.value; });
    const msg = el("td", { class: cls }, message);
    row.append(el("td", {}, sel), el("td", {}, name), ...cells.map((c) => el("td", {}, c)), msg);
    if (trials.has(key)) {
      const del = el("button", { class: "danger", title: "delete this trial" }, "×");
      del.addEventListener("click", () => deleteTrial(key));
      row.append(el("td", {}, del));
    } else row.append(el("td"));
    return row;
  }
  // "x y (1 Hz) psi u v (2 Hz) r": a channel logged at a lower rate than the rows shows its rate
  function channelText(rec) {
    const n = rec.samples || {}, out = [];
    rec.channels.forEach((c, i) => {
      out.push(c);
      const k = n[c], next = rec.channels[i + 1];
      const pair = (c === "x" && next === "y") || (c === "u" && next === "v");
      if (typeof k === "number" && k < rec.rows && !pair && rec.duration_s > 0)
        out[out.length - 1] += ` (${Number(((k - 1) / rec.duration_s).toPrecision(3))} Hz)`;
    });
    return out.join(" ");
  }
  function showTrial(rec, use) {
    trials.set(rec.id, { rec, use });
    const w = rec.warnings || [];
    trialRow(rec.id, rec.filename, [String(rec.rows), ACV.fmt(rec.duration_s, 1), channelText(rec)],
             w.length ? "warn" : "ok", w.length ? "valid; " + w.join("; ") : "valid", use);
  }

  async function uploadFile(file) {
    const key = "upload-" + file.name + "-" + file.size + "-" + Math.random().toString(36).slice(2, 7);
    trialRow(key, file.name, ["", "", ""], "", "uploading…");
    const fd = new FormData();
    fd.append("file", file, file.name);
    let r, data;
    try {
      r = await fetch("/api/trials", { method: "POST", body: fd, headers: { Authorization: "Bearer " + token } });
      data = await r.json().catch(() => ({ detail: r.statusText }));
    } catch (e) {
      trialRow(key, file.name, ["", "", ""], "bad", "upload failed: " + e.message);
      return;
    }
    if (r.status === 201) {
      document.querySelector(`tr[data-key="${CSS.escape(key)}"]`).remove();
      showTrial(data, "fit");
      log(`${file.name}: stored as trial ${data.id}` + (data.duplicate ? " (the same file was stored before)" : ""));
    } else {
      const where = [data.row != null ? `line ${data.row}` : null, data.column ? `column ${data.column}` : null].filter(Boolean).join(", ");
      trialRow(key, file.name, ["", "", ""], "bad", `refused (${r.status}${where ? "; " + where : ""}): ${data.detail}`);
    }
  }
  async function deleteTrial(id) {
    try {
      await ACV.api(`/api/trials/${id}`, { method: "DELETE", token });
      trials.delete(id);
      document.querySelector(`tr[data-key="${CSS.escape(id)}"]`).remove();
    } catch (e) { log(e.message); }
  }
  async function loadTrials() {
    for (const rec of await ACV.api("/api/trials", { token })) showTrial(rec, "skip");
  }
  function uploadAll(files) { for (const f of files) uploadFile(f); }

  const drop = $("drop");
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => { e.preventDefault(); drop.classList.remove("over"); uploadAll(e.dataTransfer.files); });
  $("files").addEventListener("change", (e) => { uploadAll(e.target.files); e.target.value = ""; });

  // -- jobs -----------------------------------------------------------------------------------
  function showJob(j) {
    $("bar").value = j.progress;
    $("pct").textContent = `${j.status} ${Math.round(100 * j.progress)} %`;
    const m = $("job-msg");
    m.className = "jobmsg" + (j.status === "failed" ? " bad" : "");
    m.textContent = j.status === "failed" ? "failed: " + j.error : (j.message || "");
    const active = j.status === "queued" || j.status === "running";
    $("cancel").disabled = !active;
    $("start").disabled = active;
    setStatus(`job ${j.id}: ${j.status}`, j.status === "done" ? true : j.status === "failed" ? false : undefined);
    if (j.status === "done" && j.model_id) { showResult(j.model_id); loadModels(); }
  }
  function follow(id) {
    if (source) source.close();
    jobId = id;
    source = new EventSource(q(`/api/identifications/${id}/events`));
    source.addEventListener("status", (e) => {
      const j = JSON.parse(e.data);
      showJob(j);
      if (["done", "failed", "cancelled"].includes(j.status)) { source.close(); source = null; }
    });
    source.onerror = () => { if (source && source.readyState === EventSource.CLOSED) log("progress stream closed"); };
  }
  // sensor calibration is fitted by output error only
  const syncCalibrate = () => { for (const b of ["cal-gnss", "cal-heading"]) $(b).disabled = $("method").value !== "oe"; };
  $("method").addEventListener("change", syncCalibrate);
  syncCalibrate();
  $("start").addEventListener("click", async () => {
    const ids = [...trials.values()].filter((t) => t.use === "fit").map((t) => t.rec.id);
    const held = [...trials.values()].filter((t) => t.use === "hold").map((t) => t.rec.id);
    if (!ids.length) { $("job-msg").textContent = "set at least one valid trial log to \"fit\""; return; }
    let options;
    try { options = JSON.parse($("options").value || "{}"); } catch (e) { $("job-msg").textContent = "options: " + e.message; return; }
    if ($("base").value && $("base").value !== "default") options.base_model_id = $("base").value;
    if ($("noise").value === "estimate" && !("noise" in options)) options.noise = "estimate";
    if ($("outliers").value === "keep" && !("outliers" in options)) options.outliers = "keep";
    const cal = [["cal-gnss", "gnss_offset"], ["cal-heading", "heading_bias"]].filter(([b]) => $(b).checked && !$(b).disabled).map(([, v]) => v);
    if (cal.length && !("calibrate" in options)) options.calibrate = cal;
    try {
      const j = await ACV.api("/api/identifications", { method: "POST", token, body: { trial_ids: ids, held_out_trial_ids: held, method: $("method").value, options } });
      log(`job ${j.id} queued: ${j.method} on ${ids.length} trial(s)` + (held.length ? `, validated on ${held.length} held out` : ", validated on the fitted trials (none held out)"));
      $("result").hidden = true;
      showJob(j);
      follow(j.id);
    } catch (e) { $("job-msg").className = "jobmsg bad"; $("job-msg").textContent = e.message; }
  });
  $("cancel").addEventListener("click", async () => {
    if (!jobId) return;
    try { showJob(await ACV.api(`/api/identifications/${jobId}/cancel`, { method: "POST", token })); }
    catch (e) { log(e.message); }
  });

  // -- results and models ---------------------------------------------------------------------
  async function showResult(id) {
    modelId = id;
    const rep = await ACV.api(q(`/api/models/${id}/report`), { token });
    $("result").hidden = false;
    $("result-id").textContent = id;
    $("report-link").href = q(`/api/models/${id}/report?format=html`);
    $("model-link").href = q(`/api/models/${id}`);
    const c = rep.counts || {};
    $("counts").textContent = `${rep.method}: ${c.identified ?? "?"} identified, ${c.combination ?? "?"} only in combination, ${c["not identified"] ?? "?"} not identified`;
    const body = $("coef").querySelector("tbody");
    // As the report: a value only where the data determine it (the model file keeps a number for
    // every coefficient, so it can be flown; the cell's tooltip says which).
    const shown = (r) => r.identified || r.status === "fixed";
    const label = { combination: "in combination", "not identified": "not identified" };
    body.replaceChildren(...rep.coefficients.map((r) => el("tr", { class: r.identified ? "identified" : "" },
      el("td", {}, r.name), el("td", {}, r.unit || ""),
      shown(r) ? el("td", { class: "n" }, num(r.estimate))
               : el("td", { class: "n undetermined", title: `not determined by these trials; the model file keeps ${num(r.estimate)}` }, label[r.status] || r.status),
      el("td", { class: "n" }, shown(r) ? num(r.std) : "–"), el("td", { class: "n" }, num(r.posterior_over_prior)),
      el("td", {}, r.status), el("td", {}, r.identified ? "yes" : "no"))));
    const combos = rep.combinations || [];
    $("combos").hidden = !combos.length;
    $("combos").querySelector("tbody").replaceChildren(...combos.map((c) => el("tr", { class: c.informed ? "identified" : "" },
      el("td", {}, c.expression), el("td", { class: "n" }, c.informed ? num(c.estimate) : "not informed"),
      el("td", { class: "n" }, c.informed ? num(c.std) : "–"), el("td", { class: "n" }, num(c.posterior_over_prior)),
      el("td", {}, c.note || ""))));
    $("warnings").replaceChildren(...(rep.warnings || []).map((w) => el("li", {}, w)));
    $("advice").textContent = rep.advice && rep.advice.summary ? rep.advice.summary : "no experiment advice in this report";
    const v = rep.validation;
    $("validation-title").textContent = !v ? "Validation: none" : v.held_out === false
      ? "Validation on the fitted trials (none held out: this shows the fit, not a prediction)"
      : `Validation on ${v.trials.length} held-out trial(s)`;
    $("figures").replaceChildren(...rep.figures.map((f) => el("img", { src: f.url, alt: f.name })));
  }
  async function fly(id) {
    try {
      const s = await ACV.api("/api/sessions", { method: "POST", token, body: { model_id: id, name: "model " + id.slice(0, 8) } });
      localStorage.setItem("acv-control-" + s.id, s.control_token);
      const url = `/trainee?session=${encodeURIComponent(s.id)}&control=${encodeURIComponent(s.control_token)}`;
      log(`session ${s.id} flies model ${id}: ${url}`);
      window.open(url, "_blank");
    } catch (e) { log(e.message); }
  }
  $("fly").addEventListener("click", () => modelId && fly(modelId));
  async function loadModels() {
    const models = await ACV.api("/api/models", { token });
    const base = $("base"), keep = base.value;
    base.replaceChildren(...models.map((m) => el("option", { value: m.id }, m.id === "default" ? "default model" : m.name + " (" + m.id + ")")));
    base.value = keep || "default";
    $("models").replaceChildren(...models.map((m) => {
      const tr = el("tr", {}, el("td", {}, m.id === "default" ? "default (sim/data/default_mmg.json)" : `${m.name} (${m.id})`),
        el("td", {}, m.method || "–"), el("td", {}, String(m.trial_ids.length)));
      const td = el("td");
      if (m.has_report) td.append(el("button", { onclick: () => showResult(m.id) }, "result"), " ");
      td.append(el("button", { onclick: () => fly(m.id) }, "fly"));
      tr.append(td);
      return tr;
    }));
  }

  async function init() {
    $("nav").append(el("a", { href: q("/instructor") }, "instructor"), el("a", { href: "/docs" }, "API docs"));
    if (!token) { setStatus("no token", false); $("job-msg").textContent = "open the identification link the server printed (it carries ?token=...)"; return; }
    try {
      await Promise.all([loadTrials(), loadModels()]);
      setStatus("ready", true);
      const running = (await ACV.api("/api/identifications", { token })).find((j) => j.status === "queued" || j.status === "running");
      if (running) { showJob(running); follow(running.id); }
    } catch (e) { setStatus("error", false); $("job-msg").textContent = e.message; }
  }
  init();
})();
