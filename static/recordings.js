// Recordings and replay: the list of recordings (GET /api/recordings), their debriefs, and a
// replay of one or more of them together on a north-up plan with a timeline (play, pause, seek,
// 1x to 16x; the commands and instructor actions marked on it).  Each recording's time is its
// own session time from its first sample, so runs of one exercise line up at their starts.
// URL: /recordings?token=<role token>[&replay=id1,id2].  Positions x north, y east [m].
"use strict";
(() => {
  // a colour swatch (its colour set through the CSSOM: the pages' policy allows no style attribute)
  function swatch(colour) { const e = ACV.el("span", { class: "swatch" }); e.style.background = colour; return e; }
  const token = ACV.params.get("token");
  const $ = (id) => document.getElementById(id);
  const call = (path, opts = {}) => ACV.api(path, { ...opts, token });
  const COLOURS = ["#ff4fd8", "#ffe14a", "#3ddc84", "#5ab0ff", "#ff8a3d"];
  const KN = 1852 / 3600, DEG = 180 / Math.PI;
  $("to-instructor").search = location.search.replace(/[&?]replay=[^&]*/, "");
  function showError(t) { $("banner-text").textContent = t; $("banner").hidden = false; }
  $("banner-close").addEventListener("click", () => { $("banner").hidden = true; });

  // -- the list ------------------------------------------------------------------------------
  let role = null;
  async function loadList() {
    try { role = (await call("/api/whoami")).role; } catch (e) { showError(String(e.message || e)); return; }
    let recs;
    try { recs = await call("/api/recordings?limit=1000"); } catch (e) { showError(String(e.message || e)); return; }
    const tb = $("recs");
    tb.replaceChildren();
    if (!recs.length) tb.append(ACV.el("tr", {}, ACV.el("td", { colspan: "7" }, "no recordings yet")));
    for (const r of recs.slice().reverse()) {
      const box = ACV.el("input", { type: "checkbox", value: r.id, "aria-label": `tick ${r.name}` });
      const q = `?token=${encodeURIComponent(token)}`;
      const links = ACV.el("td", {},
        ACV.el("a", { href: `/api/recordings/${r.id}/debrief.html${q}`, target: "_blank", class: "debrief" }, "debrief"),
        ACV.el("a", { href: `/api/recordings/${r.id}/track.csv${q}` }, "CSV"));
      if (role === "instructor" && !r.running) {
        links.append(ACV.el("button", { class: "danger small", onclick: async () => {
          if (!confirm(`Delete the recording of ${r.name} (${r.duration_s.toFixed(0)} s) for good?`)) return;
          try { await call(`/api/recordings/${r.id}`, { method: "DELETE" }); loadList(); }
          catch (e) { showError(String(e.message || e)); }
        } }, "delete"));
      }
      const score = r.score ? `${r.score.total}${r.score.finished ? "" : " (so far)"}` : "–";
      tb.append(ACV.el("tr", { "data-id": r.id }, ACV.el("td", {}, box), ACV.el("td", {}, r.name + (r.running ? " (running)" : "")),
        ACV.el("td", {}, r.exercise || "–"), ACV.el("td", {}, new Date(r.started_at * 1000).toLocaleString()),
        ACV.el("td", {}, r.duration_s.toFixed(1)), ACV.el("td", {}, score), links));
    }
  }
  $("replay-btn").addEventListener("click", () => {
    const ids = Array.from(document.querySelectorAll("#recs input:checked")).map((b) => b.value);
    if (!ids.length) { showError("tick at least one recording to replay"); return; }
    openReplay(ids);
  });

  // -- replay --------------------------------------------------------------------------------
  const R = { runs: [], t: 0, tMax: 0, rate: 1, playing: false, last: null };
  window.replay = R;          // for the tests and the console: runs, t, play(), seek(t)

  async function openReplay(ids) {
    try {
      R.runs = await Promise.all(ids.map(async (id, k) => {
        const [rec, tr, ev] = await Promise.all([call(`/api/recordings/${id}`), call(`/api/recordings/${id}/track.json`),
          call(`/api/recordings/${id}/events?limit=1000&kind=command`).then(async (c) =>
            c.concat(await call(`/api/recordings/${id}/events?limit=1000&exclude=command`)))]);
        let scenery = [];
        if (rec.exercise) {
          try {
            const ex = await call(`/api/exercises/${encodeURIComponent(rec.exercise)}`);
            scenery = (ex.objectives || []).filter((o) => o.a && o.b).map((o) => [o.a, o.b, o.id]);
          } catch (e) { /* an exercise removed since: no scenery */ }
        }
        const t0 = tr.rows ? tr.t[0] : 0;
        return { rec, tr, ev, scenery, t0, colour: COLOURS[k % COLOURS.length], dur: tr.rows ? tr.t[tr.rows - 1] - t0 : 0 };
      }));
    } catch (e) { showError(String(e.message || e)); return; }
    R.tMax = Math.max(0, ...R.runs.map((r) => r.dur));
    $("seek").max = R.tMax.toFixed(1);
    $("replay").hidden = false;
    const ul = $("actions");
    ul.replaceChildren();
    for (const r of R.runs) for (const e of r.ev) if (e.kind !== "command") {
      ul.append(ACV.el("li", {}, swatch(r.colour), ` ${r.rec.name}, `
        + `${(e.t_s - r.t0).toFixed(1)} s: ${e.kind} ${JSON.stringify(e.data)}`));
    }
    const u = new URL(location.href);
    u.searchParams.set("replay", ids.join(","));
    history.replaceState(null, "", u);
    fitView();
    seek(0);
  }

  function sampleAt(run, t) {        // index of the last row at or before t (run time)
    const ts = run.tr.t, target = run.t0 + t;
    let lo = 0, hi = run.tr.rows - 1;
    if (hi < 0) return -1;
    if (target >= ts[hi]) return hi;
    while (hi - lo > 1) { const m = (lo + hi) >> 1; if (ts[m] <= target) lo = m; else hi = m; }
    return lo;
  }

  function seek(t) {
    R.t = Math.max(0, Math.min(R.tMax, t));
    $("seek").value = R.t.toFixed(1);
    $("time").textContent = `${R.t.toFixed(1)} s`;
    const tb = $("readout");
    tb.replaceChildren();
    for (const r of R.runs) {
      const i = sampleAt(r, R.t), tr = r.tr;
      const cells = i < 0 ? ["–", "–", "–", "–", "–", "–"] : [
        (tr.t[i] - r.t0).toFixed(1), (Math.hypot(tr.u[i], tr.v[i]) / KN).toFixed(1),
        ACV.deg360(tr.psi[i] * DEG), ACV.signed(Math.atan2(-tr.v[i], tr.u[i]) * DEG, 1),   // drift: heading - course
        ACV.fmt(tr.rudder[i] * DEG, 1), ACV.fmt(50 * (tr.pitch_p[i] + tr.pitch_s[i]), 0)];
      tb.append(ACV.el("tr", {}, ACV.el("td", {}, swatch(r.colour)),
        ACV.el("td", {}, r.rec.name), ...cells.map((c) => ACV.el("td", { class: "num" }, c))));
    }
    draw();
  }
  R.seek = seek;

  function play(on) {
    R.playing = on === undefined ? !R.playing : on;
    if (R.playing && R.t >= R.tMax) R.t = 0;
    $("play").textContent = R.playing ? "❚❚ pause" : "▶ play";
    R.last = null;
    if (R.playing) requestAnimationFrame(frame);
  }
  R.play = play;
  function frame(now) {
    if (!R.playing) return;
    if (R.last !== null) seek(R.t + (now - R.last) / 1000 * R.rate);
    R.last = now;
    if (R.t >= R.tMax) { play(false); return; }
    requestAnimationFrame(frame);
  }
  $("play").addEventListener("click", () => play());
  $("rate").addEventListener("change", (e) => { R.rate = Number(e.target.value); });
  $("seek").addEventListener("input", (e) => seek(Number(e.target.value)));
  window.addEventListener("keydown", (e) => { if (e.key === " " && !$("replay").hidden) { e.preventDefault(); play(); } });

  // -- drawing: north up, east to the right ----------------------------------------------------
  const V = { cx: 0, cy: 0, half: 500 };
  function fitView() {
    let xs = [], ys = [];
    for (const r of R.runs) { xs = xs.concat(r.tr.x); ys = ys.concat(r.tr.y); for (const [a, b] of r.scenery) { xs.push(a[0], b[0]); ys.push(a[1], b[1]); } }
    if (!xs.length) return;
    const minx = Math.min(...xs), maxx = Math.max(...xs), miny = Math.min(...ys), maxy = Math.max(...ys);
    V.cx = (minx + maxx) / 2; V.cy = (miny + maxy) / 2; V.half = Math.max(maxx - minx, maxy - miny, 100) / 2 * 1.15;
  }
  function draw() {
    const c = $("plan"), d = window.devicePixelRatio || 1, rect = c.getBoundingClientRect();
    c.width = Math.max(1, rect.width * d); c.height = Math.max(1, rect.height * d);
    const g = c.getContext("2d"), W = c.width, H = c.height, s = Math.min(W, H) / 2 / V.half;
    const px = (e) => W / 2 + (e - V.cy) * s, py = (n) => H / 2 - (n - V.cx) * s;
    g.fillStyle = "#0b2a3f"; g.fillRect(0, 0, W, H);
    g.lineWidth = 2 * d;
    for (const r of R.runs) for (const [a, b] of r.scenery) {
      g.strokeStyle = "#e8eef2"; g.beginPath(); g.moveTo(px(a[1]), py(a[0])); g.lineTo(px(b[1]), py(b[0])); g.stroke();
    }
    for (const r of R.runs) {
      const tr = r.tr, i = sampleAt(r, R.t);
      g.strokeStyle = r.colour; g.globalAlpha = 0.35; g.beginPath();
      for (let k = 0; k < tr.rows; k++) { const X = px(tr.y[k]), Y = py(tr.x[k]); k ? g.lineTo(X, Y) : g.moveTo(X, Y); }
      g.stroke(); g.globalAlpha = 1; g.beginPath();
      for (let k = 0; k <= i; k++) { const X = px(tr.y[k]), Y = py(tr.x[k]); k ? g.lineTo(X, Y) : g.moveTo(X, Y); }
      g.stroke();
      if (i >= 0) {                  // the craft: a triangle pointing along its heading
        const X = px(tr.y[i]), Y = py(tr.x[i]), h = tr.psi[i], L = 12 * d;
        g.fillStyle = r.colour; g.beginPath();
        g.moveTo(X + L * Math.sin(h), Y - L * Math.cos(h));
        g.lineTo(X + 0.5 * L * Math.sin(h + 2.5), Y - 0.5 * L * Math.cos(h + 2.5));
        g.lineTo(X + 0.5 * L * Math.sin(h - 2.5), Y - 0.5 * L * Math.cos(h - 2.5));
        g.closePath(); g.fill();
      }
    }
    const bar = [10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000].find((m) => m * s > W / 8) || 10000;
    g.strokeStyle = "#e8eef2"; g.fillStyle = "#e8eef2"; g.font = `${11 * d}px sans-serif`;
    g.beginPath(); g.moveTo(10 * d, H - 12 * d); g.lineTo(10 * d + bar * s, H - 12 * d); g.stroke();
    g.fillText(bar >= 1000 ? `${bar / 1000} km` : `${bar} m`, 10 * d, H - 18 * d);
    g.fillText("N ↑", W - 34 * d, 16 * d);
    drawMarks();
  }
  function drawMarks() {             // commands (short ticks) and instructor actions (tall) on the timeline
    const c = $("marks"), d = window.devicePixelRatio || 1, rect = c.getBoundingClientRect();
    c.width = Math.max(1, rect.width * d); c.height = Math.max(1, rect.height * d);
    const g = c.getContext("2d"), W = c.width, H = c.height;
    g.clearRect(0, 0, W, H);
    for (const r of R.runs) for (const e of r.ev) {
      const X = R.tMax > 0 ? (e.t_s - r.t0) / R.tMax * W : 0;
      g.fillStyle = r.colour;
      g.fillRect(X, e.kind === "command" ? H * 0.6 : 0, Math.max(1, d), e.kind === "command" ? H * 0.4 : H);
    }
    g.fillStyle = "#fff"; g.fillRect(R.tMax > 0 ? R.t / R.tMax * W : 0, 0, 2 * d, H);
  }
  window.addEventListener("resize", () => { if (!$("replay").hidden) draw(); });

  loadList().then(() => {
    const ids = (ACV.params.get("replay") || "").split(",").filter(Boolean);
    if (ids.length) openReplay(ids);
  });
})();
