// Exercises on the trainee and the instructor pages (issue 13; docs/exercises.md, docs/protocol.md).
// Trainee page: the briefing, the current objective with its live numbers (the WebSocket's
// "objective" messages), the objectives' states, the score at the end, the instructor's notices
// ("notice" messages) and a "paused" badge (the state's paused).  trainee.js hands every WebSocket
// message to ACVExercise.onMessage(message, {sessionId, control, token}).
// Instructor page: an "Exercise control" panel: start a session on an exercise (the picker), and for
// every session its live controls (rudder, pitch, bow thruster), its score, and pause / resume /
// reset / reposition.
"use strict";
const ACVExercise = (() => {
  const el = (...a) => ACV.el(...a);
  const fmt = (v, n = 0) => ACV.fmt(v, n);
  const deg3 = ACV.deg360;
  const side = (v, pos = "stbd", neg = "port") => (v >= 0 ? `${fmt(Math.abs(v))} m ${pos}` : `${fmt(Math.abs(v))} m ${neg}`);
  const ICON = { pending: "○", passed: "✔", failed: "✘" };

  // -- the trainee page ----------------------------------------------------------------------
  const T = { sid: null, ctx: null, panel: null, def: null, finished: false, toastTimer: null, loading: false };

  function liveText(c) {
    if (!c) return "";
    const parts = [];
    if (c.bearing_deg !== undefined && c.distance_m !== undefined) parts.push(`bearing ${deg3(c.bearing_deg)}° · ${fmt(c.distance_m)} m`);
    if (c.cross_track_m !== undefined) parts.push(`cross-track ${side(c.cross_track_m)}`);
    if (c.type === "heading_hold") parts.push(`heading ${fmt(c.heading_deg, 1)}° (target ${deg3(c.target_heading_deg)}° ±${c.tol_deg}°) · held ${fmt(c.held_s)} / ${c.hold_s} s`);
    if (c.type === "beach_landing") parts.push(`heading ${fmt(c.heading_deg)}° (${deg3(c.target_heading_deg)}° ±${c.tol_deg}°)`);
    if (c.type === "stop_in_box") parts.push(`box centre ${fmt(c.to_centre_m)} m ahead along it, ${side(c.off_axis_m)} · stop under ${c.stop_kn} kn`);
    if (c.type === "well_deck") parts.push(`stern gate ${fmt(c.to_gate_m)} m · off the centreline ${side(c.off_centreline_m)} (clearance ±${c.half_clearance_m} m) · closing ${fmt(c.closing_kn, 1)} kn / ${c.max_closing_kn} kn`);
    let sp = `speed ${fmt(c.speed_kn, 1)} kn`;
    if (c.min_kn !== undefined) sp += ` (at least ${c.min_kn})`;
    if (c.max_kn !== undefined) sp += ` (at most ${c.max_kn})`;
    parts.push(sp);
    if (c.time_left_s !== undefined) parts.push(`${fmt(c.time_left_s)} s left`);
    return parts.join(" · ");
  }

  function buildPanel(sc) {
    const aside = document.getElementById("conning");
    if (!aside) return null;
    const p = el("section", { id: "exercise", class: "exercise", "aria-label": "exercise" },
      el("div", { class: "ex-head" }, el("b", { id: "ex-name" }, sc.name || sc.exercise),
        el("span", { id: "ex-total", class: "ex-total", title: "score so far (0-100)" }, "")),
      el("details", { id: "ex-briefing", open: "" }, el("summary", {}, "briefing"), el("p", { id: "ex-briefing-text" }, sc.briefing || "")),
      el("div", { id: "ex-current", class: "ex-current" }, el("div", { id: "ex-cur-label", class: "ex-cur-label" }, "–"),
        el("div", { id: "ex-live", class: "ex-live" }, "")),
      el("ol", { id: "ex-objectives", class: "ex-objectives" }),
      el("div", { id: "ex-result", class: "ex-result", hidden: "" }));
    aside.prepend(p);
    return p;
  }

  function renderObjectives(list) {
    const ol = document.getElementById("ex-objectives");
    if (!ol) return;
    ol.replaceChildren(...list.map((o) => el("li", { class: "ex-" + o.status, "data-id": o.id, title: o.detail },
      el("span", { class: "ex-icon" }, ICON[o.status] || "?"), ` ${o.label || o.id}`,
      o.status !== "pending" ? el("span", { class: "ex-score" }, ` ${fmt(o.score)}`) : "",
      o.status !== "pending" ? el("div", { class: "ex-detail" }, o.detail) : "")));
  }

  function showResult(m) {
    const r = document.getElementById("ex-result");
    if (!r) return;
    r.hidden = false;
    r.replaceChildren(el("div", { class: "ex-final" }, "Exercise finished: score ", el("b", { id: "ex-final-total" }, fmt(m.total, 1)), " / 100"),
      m.collision ? el("div", { class: "ex-collision" }, m.collision) : "",
      el("table", { class: "ex-table" }, el("tbody", {}, ...m.objectives.map((o) =>
        el("tr", { class: "ex-" + o.status }, el("td", {}, o.label || o.id), el("td", {}, o.status), el("td", {}, fmt(o.score, 1)),
          el("td", {}, o.detail))))));
    const b = document.getElementById("ex-briefing");
    if (b) b.open = false;
  }

  function onObjective(m) {
    if (!T.panel) return;
    document.getElementById("ex-total").textContent = `${fmt(m.total, 1)} / 100`;
    const cur = m.current;
    document.getElementById("ex-cur-label").textContent = m.finished ? "finished" : cur ? cur.label : "–";
    document.getElementById("ex-live").textContent = m.finished ? "" : liveText(cur);
    renderObjectives(m.objectives);
    if (m.finished && !T.finished) { T.finished = true; showResult(m); }
    if (!m.finished && T.finished) { T.finished = false; document.getElementById("ex-result").hidden = true; }
    if (window.ACVChart && T.def) {
      const status = {};
      for (const o of m.objectives) if (o.status !== "pending") status[o.id] = o.status;
      ACVChart.setSceneryAll({ definition: T.def, t_s: m.t_s, current: cur ? cur.id : null, status });
    }
  }

  function toast(text) {
    const view = document.getElementById("viewbox") || document.body;
    let t = document.getElementById("ex-notice");
    if (!t) { t = el("div", { id: "ex-notice", class: "ex-notice", role: "status" }); view.append(t); }
    t.textContent = text;
    t.hidden = false;
    clearTimeout(T.toastTimer);
    T.toastTimer = setTimeout(() => { t.hidden = true; }, 8000);
  }

  function showPaused(paused) {
    let b = document.getElementById("ex-paused");
    if (!b) {
      const status = document.getElementById("status");
      if (!status) return;
      b = el("span", { id: "ex-paused", class: "ex-paused", title: "the instructor paused the session: the clock and the craft stand still" }, "paused");
      status.after(b);
    }
    b.hidden = !paused;
    const clock = document.getElementById("h-t");
    if (clock) {
      let c = document.getElementById("ex-clock-paused");
      if (!c) { c = el("span", { id: "ex-clock-paused", class: "ex-clock-paused" }, " (paused)"); clock.after(c); }
      c.hidden = !paused;
    }
  }

  async function loadExercise(ctx) {
    if (T.loading) return;
    T.loading = true;
    try {
      const q = new URLSearchParams({ definition: "true" });
      if (ctx.control) q.set("control", ctx.control);
      const sc = await ACV.api(`/api/sessions/${encodeURIComponent(ctx.sessionId)}/score?${q}`, { token: ctx.token || undefined });
      if (T.sid !== ctx.sessionId) return;
      T.def = sc.definition;
      if (T.panel) T.panel.remove();
      T.panel = buildPanel(sc);
      T.finished = false;
      onObjective({ ...sc, current: null, objectives: sc.objectives });
    } catch (e) {
      if (T.panel) { T.panel.remove(); T.panel = null; }      // 404: this session runs no exercise
      T.def = null;
    } finally { T.loading = false; }
  }

  function onMessage(m, ctx) {
    if (!ctx || !ctx.sessionId) return;
    // the hello names the session's exercise (null: a free session, which has no score to ask for)
    if (m.type === "hello" && T.sid !== ctx.sessionId) {
      T.sid = ctx.sessionId; T.ctx = ctx;
      if (m.exercise) loadExercise(ctx);
      else if (T.panel) { T.panel.remove(); T.panel = null; T.def = null; }
    }
    else if (m.type === "state") showPaused(!!m.paused);
    else if (m.type === "objective") {
      if (!T.panel && !T.loading) { T.sid = ctx.sessionId; loadExercise(ctx); }
      onObjective(m);
    } else if (m.type === "notice") toast(m.detail);
  }

  // -- the instructor page -------------------------------------------------------------------
  const I = { token: ACV.params.get("token"), rows: new Map(), scores: new Map(), list: [], tick: 0, role: null };
  const call = (path, opts = {}) => ACV.api(path, { ...opts, token: I.token });

  function instructorPanel() {
    const host = document.querySelector("main.instructor section");
    if (!host) return;
    const box = el("fieldset", { id: "exercise-control", class: "exercise-control" }, el("legend", {}, "Exercise control"),
      el("div", { class: "ex-new" },
        el("label", {}, "exercise ", el("select", { id: "ex-pick", title: "the exercise the new session runs" }, el("option", { value: "" }, "(free run: no exercise)"))),
        el("label", {}, " name ", el("input", { id: "ex-name-in", maxlength: "40", placeholder: "trainee" })),
        el("button", { id: "ex-create", title: "a new session at the exercise's start, wind and model" }, "start session"),
        el("div", { id: "ex-pick-briefing", class: "ex-pick-briefing" }), el("div", { id: "ex-created", class: "ex-created" })),
      el("table", { class: "ex-sessions" },
        el("thead", {}, el("tr", {}, ...["name", "exercise", "t [s]", "rudder [°] act/cmd", "pitch P/S", "bow", "score", ""].map((h) => el("th", {}, h)))),
        el("tbody", { id: "ex-sessions" })),
      el("div", { id: "ex-repos", class: "ex-repos", hidden: "" }, "reposition ", el("b", { id: "ex-repos-name" }, ""), ": ",
        el("label", {}, "x ", el("input", { id: "ex-rx", type: "number", step: "10" }), " m N "),
        el("label", {}, "y ", el("input", { id: "ex-ry", type: "number", step: "10" }), " m E "),
        el("label", {}, "heading ", el("input", { id: "ex-rh", type: "number", min: "0", max: "360", step: "5" }), " ° "),
        el("label", {}, "speed ", el("input", { id: "ex-rs", type: "number", min: "0", max: "60", step: "1" }), " kn "),
        el("button", { id: "ex-repos-go" }, "move"), el("button", { id: "ex-repos-cancel" }, "cancel")),
      el("div", { id: "ex-msg", class: "ex-msg", role: "status" }));
    host.prepend(box);
    document.getElementById("ex-create").addEventListener("click", createSession);
    document.getElementById("ex-pick").addEventListener("change", showPickBriefing);
    document.getElementById("ex-repos-cancel").addEventListener("click", () => { document.getElementById("ex-repos").hidden = true; });
    document.getElementById("ex-repos-go").addEventListener("click", reposition);
    // pause, reset and reposition need the instructor token (or the session's own control token,
    // which this page has not): with any other token they are not shown (issue 22.8)
    call("/api/whoami").then((w) => { I.role = w.role; showActions(); }).catch(() => { I.role = null; showActions(); });
    loadExercises();
    refreshInstructor();
    setInterval(refreshInstructor, 500);
  }
  function showActions() {
    for (const r of I.rows.values()) r.actions.hidden = I.role !== "instructor";
  }

  // Errors go where the user looks: the page's banner at the top (instructor.html), else the panel.
  function say(text, bad) {
    const banner = document.getElementById("banner"), bt = document.getElementById("banner-text");
    if (bad && banner && bt) { bt.textContent = text; banner.hidden = false; }
    const m = document.getElementById("ex-msg");
    m.textContent = bad && banner ? "" : text; m.className = "ex-msg" + (bad ? " bad" : "");
  }

  async function loadExercises() {
    try {
      I.list = await call("/api/exercises");
      const sel = document.getElementById("ex-pick");
      for (const e of I.list) sel.append(el("option", { value: e.id }, `${e.name} (${e.id})`));
    } catch (e) { say(e.message, true); }
  }
  function showPickBriefing() {
    const id = document.getElementById("ex-pick").value, e = I.list.find((x) => x.id === id);
    document.getElementById("ex-pick-briefing").textContent = e ? e.briefing : "";
  }

  async function createSession() {
    const body = {}, ex = document.getElementById("ex-pick").value, name = document.getElementById("ex-name-in").value.trim();
    if (ex) body.exercise = ex;
    if (name) body.name = name;
    try {
      const s = await call("/api/sessions", { method: "POST", body });
      const link = `${location.origin}/trainee?session=${s.id}&control=${encodeURIComponent(s.control_token)}`;
      document.getElementById("ex-created").replaceChildren("Trainee link for ", el("b", {}, s.name), ": ", el("a", { href: link, target: "_blank", id: "ex-created-link" }, link));
      say(`started ${s.name}${ex ? " on " + ex : ""}`);
      refreshInstructor();
    } catch (e) { say(e.message, true); }
  }

  async function act(sid, action, body) {
    try {
      await call(`/api/sessions/${sid}/${action}`, { method: "POST", body });
      const row = I.rows.get(sid);
      say(`${action}: ${row ? row.name : sid}`);
      refreshInstructor();
    } catch (e) { say(e.message, true); }
  }

  function openReposition(s) {
    const st = s.state;
    document.getElementById("ex-repos").hidden = false;
    document.getElementById("ex-repos").dataset.id = s.id;
    document.getElementById("ex-repos-name").textContent = s.name;
    document.getElementById("ex-rx").value = Math.round(st.x_m);
    document.getElementById("ex-ry").value = Math.round(st.y_m);
    document.getElementById("ex-rh").value = Math.round(st.heading_deg) % 360;
    document.getElementById("ex-rs").value = Math.round(st.speed_kn);
  }
  function reposition() {
    const box = document.getElementById("ex-repos"), v = (id) => Number(document.getElementById(id).value);
    act(box.dataset.id, "reposition", { x_m: v("ex-rx"), y_m: v("ex-ry"), heading_deg: v("ex-rh"), speed_kn: v("ex-rs") });
    box.hidden = true;
  }

  function newRow(s) {
    const cells = { t: el("td"), rudder: el("td"), pitch: el("td"), bow: el("td"), score: el("td", { class: "ex-score-cell" }) };
    const pause = el("button", { "data-action": "pause", title: "stop this craft's physics and clock" }, "pause");
    const reset = el("button", { "data-action": "reset", title: "back to the start (of the exercise)" }, "reset");
    const repos = el("button", { "data-action": "reposition", title: "place the craft: position, heading, speed" }, "reposition…");
    pause.addEventListener("click", () => act(s.id, pause.dataset.action));
    reset.addEventListener("click", () => act(s.id, "reset"));
    repos.addEventListener("click", () => { const cur = I.list_sessions.find((x) => x.id === s.id); if (cur) openReposition(cur); });
    const actions = el("td", { class: "ex-actions" }, pause, " ", reset, " ", repos);
    actions.hidden = I.role !== "instructor";
    const tr = el("tr", { "data-id": s.id }, el("td", { title: s.id }, s.name), el("td", {}, s.exercise || "–"),
      cells.t, cells.rudder, cells.pitch, cells.bow, cells.score, actions);
    return { tr, cells, pause, actions, name: s.name };
  }

  async function refreshInstructor() {
    if (!I.token) return;
    let list;
    try { list = await call("/api/sessions?limit=500"); } catch (e) { return; }
    I.list_sessions = list;
    const tb = document.getElementById("ex-sessions");
    const ids = new Set(list.map((s) => s.id));
    for (const [id, r] of I.rows) if (!ids.has(id)) { r.tr.remove(); I.rows.delete(id); }
    I.tick++;
    for (const s of list) {
      let r = I.rows.get(s.id);
      if (!r) { r = newRow(s); I.rows.set(s.id, r); tb.append(r.tr); }
      const st = s.state, c = r.cells;
      c.t.textContent = fmt(st.t_s) + (s.paused ? " (paused)" : "");
      c.rudder.textContent = `${fmt(st.rudder_deg, 1)} / ${fmt(st.rudder_cmd_deg, 1)}`;
      c.pitch.textContent = `${fmt(st.pitch_port, 2)} / ${fmt(st.pitch_stbd, 2)}`;
      c.bow.textContent = fmt(st.bow_thruster, 2);
      r.pause.dataset.action = s.paused ? "resume" : "pause";
      r.pause.textContent = s.paused ? "resume" : "pause";
      r.tr.classList.toggle("ex-is-paused", !!s.paused);
      if (s.exercise && (I.tick % 2 === 0 || !I.scores.has(s.id))) {
        call(`/api/sessions/${s.id}/score`).then((sc) => {
          I.scores.set(s.id, sc);
          const cur = sc.objectives.find((o) => o.id === sc.current);
          c.score.textContent = `${fmt(sc.total, 1)}${sc.finished ? " (final)" : cur ? " · " + cur.label : ""}`;
          c.score.title = sc.objectives.map((o) => `${o.label}: ${o.status} ${fmt(o.score)} – ${o.detail}`).join("\n");
        }).catch(() => {});
      } else if (!s.exercise) c.score.textContent = "–";
    }
  }

  if (document.querySelector("main.instructor")) {
    if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", instructorPanel); else instructorPanel();
  }
  return { onMessage, liveText };
})();
window.ACVExercise = ACVExercise;
