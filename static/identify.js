// Identification page: upload trial logs (drag and drop), see each file's validation, choose the
// method, start a job, follow its progress (server-sent events), read the coefficient table and
// the validation plots, fly the model in a training session. Live streams (telemetry during a sea
// trial, or a training session streamed in): the track, each coefficient's estimate and ±2 std band
// against time with its status, the innovation levels, which manoeuvre next (polled every
// LIVE_POLL_MS from GET /api/telemetry/{id}?since=<the last estimate's time it has>: only what is
// new comes, and an ended stream is not polled again); freeze a model, fly it; at the end a batch
// identification of the stored trial whose report compares the two.
// URL: /identify?token=<instructor token>  (a trainee token can read results but not upload or start)
"use strict";
(() => {
  const token = ACV.params.get("token");
  const $ = (id) => document.getElementById(id);
  const el = ACV.el;
  const trials = new Map();          // id -> {rec, use: "fit" | "hold" (held out: validated on, not fitted) | "skip"}
  let jobId = null, source = null, modelId = null;
  const LIVE_POLL_MS = 2000, LIST_POLL_MS = 3000;
  let liveId = null, liveTimer = null, liveBusy = false;
  const LIVE_HISTORY = 900, LIVE_TRACK = 3000, LIST_LIMIT = 50;     // as the server keeps (and the list's page)
  let live = { hist: [], track: [], done: false };               // the selected stream's history and track so far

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
    const on = rep.online || [];
    $("online-cmp").hidden = !on.length;
    $("online-cmp").querySelector("tbody").replaceChildren(...on.map((r) => el("tr", { "data-coef": r.name },
      el("td", {}, r.name), el("td", { class: "n" }, `${num(r.online)} ± ${num(r.online_std)}`),
      el("td", { class: "n" }, r.batch != null ? `${num(r.batch)} ± ${num(r.batch_std)}` : (STATUS[r.status] || r.status)),
      el("td", { class: "n" }, r.difference_in_std != null ? r.difference_in_std.toFixed(2) : "–"))));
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


  // -- live streams ---------------------------------------------------------------------------
  const SVG = "http://www.w3.org/2000/svg";
  const svgEl = (tag, attrs = {}) => { const e = document.createElementNS(SVG, tag); for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v); return e; };
  const STATUS = { identified: "identified", combination: "in combination", "not identified": "not identified" };
  const statusClass = (s) => s === "identified" ? "st-identified" : s === "combination" ? "st-combination" : "st-not";

  async function loadStreams() {
    let list;
    try { list = await ACV.api(`/api/telemetry?limit=${LIST_LIMIT}`, { token }); } catch (e) { return; }
    const tb = $("streams");
    if (!list.length) return;
    tb.replaceChildren(...list.map((s) => {
      const b = el("button", { onclick: () => selectStream(s.stream_id) }, "view");
      return el("tr", { "data-stream": s.stream_id, class: s.stream_id === liveId ? "selected" : "" },
        el("td", {}, s.name), el("td", {}, s.source || "websocket"), el("td", {}, s.state), el("td", { class: "n" }, String(s.samples)),
        el("td", { class: "n" }, ACV.fmt(s.t_s, 1)), el("td", {}, b));
    }));
    if (!liveId) {                          // follow the newest running stream (else the newest)
      const pick = list.find((s) => s.state === "running") || list[0];
      if (pick) selectStream(pick.stream_id);
    }
  }
  async function loadSessions() {
    const sel = $("stream-session");
    try {
      const list = await ACV.api("/api/sessions", { token });
      const keep = sel.value;
      sel.replaceChildren(...(list.length ? list.map((s) => el("option", { value: s.id }, `${s.name} (${s.id})`))
                                         : [el("option", { value: "" }, "(no running session)")]));
      if (keep && list.some((s) => s.id === keep)) sel.value = keep;
    } catch (e) { /* a trainee token may not list them */ }
  }
  $("stream-session-start").addEventListener("click", async () => {
    const sid = $("stream-session").value;
    if (!sid) { log("no session to stream: start one on the instructor or trainee page"); return; }
    try {
      const st = await ACV.api("/api/telemetry", { method: "POST", token, body: { session_id: sid } });
      log(`session ${sid} streamed into ${st.stream_id} (trial ${st.trial_id})`);
      selectStream(st.stream_id);
      loadStreams();
    } catch (e) { log(e.message); }
  });

  function selectStream(id) {
    if (id !== liveId) live = { hist: [], track: [], done: false };
    else live.done = false;                  // asked again: one more full read
    liveId = id;
    for (const tr of document.querySelectorAll("#streams tr[data-stream]")) tr.classList.toggle("selected", tr.dataset.stream === id);
    $("live").hidden = false;
    $("live-frozen").replaceChildren();
    pollLive();
  }
  async function pollLive() {
    if (!liveId || liveBusy || live.done) return;       // an ended stream has nothing new
    liveBusy = true;
    const id = liveId, last = live.hist.length ? live.hist[live.hist.length - 1].t_s : null;
    try {
      const s = await ACV.api(`/api/telemetry/${id}` + (last !== null ? `?since=${last}` : ""), { token });
      if (id !== liveId) return;
      const lastTrack = live.track.length ? live.track[live.track.length - 1][0] : -Infinity;
      live.hist.push(...(s.history || []).filter((h) => last === null || h.t_s > last));
      live.track.push(...(s.track || []).filter((p) => p[0] > lastTrack));
      if (live.hist.length > LIVE_HISTORY) live.hist.splice(0, live.hist.length - LIVE_HISTORY);
      if (live.track.length > LIVE_TRACK) live.track.splice(0, live.track.length - LIVE_TRACK);
      live.done = !!s.settled;               // ended, its last estimate and advice in: no more polls
      showLive({ ...s, history: live.hist, track: live.track });
    }
    catch (e) { $("live-state").textContent = e.message; }
    finally { liveBusy = false; }
  }

  // a small plot of one coefficient: the estimate and its ±2 std band against stream time
  function spark(hist, name, w = 260, h = 54) {
    const svg = svgEl("svg", { class: "spark", width: w, height: h, viewBox: `0 0 ${w} ${h}` });
    const pts = hist.filter((e) => e.coefficients[name]).map((e) => [e.t_s, ...e.coefficients[name]]);
    if (pts.length < 2) return svg;
    const t0 = pts[0][0], t1 = pts[pts.length - 1][0];
    let lo = Infinity, hi = -Infinity;
    for (const [, v, s] of pts) { lo = Math.min(lo, v - 2 * s); hi = Math.max(hi, v + 2 * s); }
    if (!(hi > lo)) { hi = lo + 1; }
    const X = (t) => 2 + (w - 4) * (t - t0) / Math.max(t1 - t0, 1e-9), Y = (v) => h - 2 - (h - 4) * (v - lo) / (hi - lo);
    const up = pts.map(([t, v, s]) => `${X(t).toFixed(1)},${Y(v + 2 * s).toFixed(1)}`);
    const dn = pts.slice().reverse().map(([t, v, s]) => `${X(t).toFixed(1)},${Y(v - 2 * s).toFixed(1)}`);
    svg.append(svgEl("polygon", { class: "band", points: up.concat(dn).join(" ") }),
               svgEl("polyline", { class: "line", points: pts.map(([t, v]) => `${X(t).toFixed(1)},${Y(v).toFixed(1)}`).join(" ") }));
    const lab = svgEl("text", { class: "axis", x: 3, y: 10 }); lab.textContent = `${num(hi)} … ${num(lo)}; ${t0.toFixed(0)}–${t1.toFixed(0)} s`;
    svg.append(lab);
    return svg;
  }
  function trackSvg(track) {
    const svg = $("live-track"), W = 240;
    svg.replaceChildren();
    if (track.length < 2) return;
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const [, x, y] of track) { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
    const span = Math.max(x1 - x0, y1 - y0, 10), k = (W - 20) / span;
    const cx = (y0 + y1) / 2, cy = (x0 + x1) / 2;      // east to the right, north up
    const P = ([, x, y]) => `${(W / 2 + (y - cx) * k).toFixed(1)},${(W / 2 - (x - cy) * k).toFixed(1)}`;
    svg.append(svgEl("polyline", { class: "trackline", points: track.map(P).join(" ") }));
    const end = track[track.length - 1], [ex, ey] = P(end).split(",");
    svg.append(svgEl("circle", { cx: ex, cy: ey, r: 3, fill: "#ff9a8a" }));
    const lab = svgEl("text", { class: "axis", x: 4, y: W - 4 }); lab.textContent = `${span.toFixed(0)} m across`;
    svg.append(lab);
  }
  function showLive(s) {
    $("live-name").textContent = `${s.name} (${s.stream_id})`;
    const e = s.estimate;
    $("live-state").textContent = `${s.state}: ${s.samples} samples, t = ${ACV.fmt(s.t_s, 1)} s` +
      (e ? `, estimate at ${ACV.fmt(e.t_s, 1)} s` : "") + (s.filter_error ? ` — the filter stopped: ${s.filter_error}` : "");
    $("live-state").dataset.state = s.state;
    $("live-end").hidden = s.state !== "running";
    $("live-batch").hidden = s.state === "running";
    trackSvg(s.track || []);
    const coefs = e ? e.coefficients : {};
    $("live-coef").querySelector("tbody").replaceChildren(...Object.entries(coefs).map(([n, c]) =>
      el("tr", { "data-coef": n },
        el("td", {}, n), el("td", { class: "n value", "data-value": String(c.value) }, num(c.value)),
        el("td", { class: "n", "data-std": String(c.std) }, num(c.std)),
        el("td", { class: "cstatus " + statusClass(c.status) }, STATUS[c.status] || c.status),
        el("td", {}, spark(s.history || [], n)))));
    const inn = e ? e.innovation : {};
    $("live-innovation").querySelector("tbody").replaceChildren(...Object.entries(inn).map(([ch, v]) =>
      el("tr", { "data-channel": ch }, el("td", {}, ch), el("td", { class: "n" + (v > 3 ? " lvl-bad" : "") }, num(v)))));
    const a = s.advice;
    $("live-advice").textContent = !a ? "not yet (the advice is computed every few seconds in a worker once the stream has 50 samples)"
      : a.error ? `no advice: ${a.error}` : `${a.summary} (on the trial up to ${ACV.fmt(a.t_s, 0)} s, its last 30 min at most)`;
    if (s.frozen && s.frozen.length && !$("live-frozen").childElementCount) showFrozen(s.frozen[s.frozen.length - 1].model_id);
  }
  function showFrozen(mid) {
    $("live-frozen").replaceChildren(`frozen: model ${mid} `,
      el("button", { id: "live-fly", onclick: () => fly(mid) }, "fly it in a training session"));
  }
  $("live-freeze").addEventListener("click", async () => {
    if (!liveId) return;
    try {
      const r = await ACV.api(`/api/telemetry/${liveId}/freeze`, { method: "POST", token });
      log(`stream ${liveId} frozen at t = ${ACV.fmt(r.t_s, 1)} s: model ${r.model_id}`);
      showFrozen(r.model_id);
      loadModels();
    } catch (e) { log(e.message); }
  });
  $("live-end").addEventListener("click", async () => {
    if (!liveId) return;
    try { await ACV.api(`/api/telemetry/${liveId}/end`, { method: "POST", token }); live.done = false; pollLive(); loadStreams(); }
    catch (e) { log(e.message); }
  });
  $("live-batch").addEventListener("click", async () => {
    if (!liveId) return;
    try {
      const j = await ACV.api(`/api/telemetry/${liveId}/identify`, { method: "POST", token });
      log(`job ${j.id} queued: batch ekf on the trial of stream ${liveId} (the report compares it with the online estimate)`);
      $("result").hidden = true;
      showJob(j);
      follow(j.id);
    } catch (e) { log(e.message); }
  });

  async function init() {
    $("nav").append(el("a", { href: q("/instructor") }, "instructor"), el("a", { href: "/docs" }, "API docs"));
    if (!token) { setStatus("no token", false); $("job-msg").textContent = "open the identification link the server printed (it carries ?token=...)"; return; }
    try {
      await Promise.all([loadTrials(), loadModels()]);
      setStatus("ready", true);
      const running = (await ACV.api("/api/identifications", { token })).find((j) => j.status === "queued" || j.status === "running");
      if (running) { showJob(running); follow(running.id); }
      loadStreams(); loadSessions();
      setInterval(loadStreams, LIST_POLL_MS);
      setInterval(loadSessions, 10000);
      liveTimer = setInterval(pollLive, LIVE_POLL_MS);
    } catch (e) { setStatus("error", false); $("job-msg").textContent = e.message; }
  }
  init();
})();
