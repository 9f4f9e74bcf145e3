// Instructor page: all sessions, wind presets and scenarios for one or all, create/delete.
// URL: /instructor?token=<instructor token>.  The page asks the server whose token it has
// (GET /api/whoami) and shows only what that role may do; errors go to the banner at the top.
"use strict";
(() => {
  const token = ACV.params.get("token");
  const $ = (id) => document.getElementById(id);
  let selected = null;
  let role = null;          // "instructor" | "trainee" | null (no valid token)
  for (const id of ["to-identify", "to-recordings"]) $(id).search = location.search;   // the same token

  function log(text) {
    const l = $("log");
    l.textContent = `${new Date().toLocaleTimeString()} ${text}\n` + l.textContent.slice(0, 3000);
  }
  function showError(text) {            // where the user looks: the banner at the top of the page
    $("banner-text").textContent = text;
    $("banner").hidden = false;
    log(text);
  }
  function clearError() { $("banner").hidden = true; }
  $("banner-close").addEventListener("click", clearError);
  const call = (path, opts = {}) => ACV.api(path, { ...opts, token });

  function windText(w) {
    let t = w.speed_mps > 0 ? `${ACV.fmt(w.speed_mps)} m/s from ${ACV.deg360(w.from_deg)}°` : "calm";
    if (w.gust_speed_mps || w.gust_dir_deg) t += ` ±${ACV.fmt(w.gust_speed_mps)} m/s ±${ACV.fmt(w.gust_dir_deg, 0)}°`;
    return t;
  }
  function eventText(e) {
    const to = e.speed_mps > 0 ? `${ACV.fmt(e.speed_mps)} m/s from ${ACV.deg360(e.from_deg)}°` : "calm";
    if (e.starts_in_s > 0) {
      const how = e.kind === "ramp" ? `ramp over ${ACV.fmt(e.ramp_s, 0)} s to` : "step to";
      return `then ${how} ${to} in ${ACV.fmt(e.starts_in_s, 0)} s`;
    }
    return `ramping to ${to} (${ACV.fmt(e.ends_in_s, 0)} s left)`;
  }
  // The wind column: the mean wind blowing now (the scenario's events so far included), then
  // the events still to come; the gusty value of the last step and the scenario as applied in
  // the tooltip.
  function windCell(s) {
    const st = s.state;
    const title = `blowing at the last step (gusts included): ${ACV.fmt(st.wind_speed_mps)} m/s from ` +
      `${ACV.deg360(st.wind_from_deg)}°\nscenario applied ${ACV.fmt(s.wind_now.t_s, 0)} s ago: ` +
      `${windText(s.wind)}, ${s.wind.events.length} event(s)`;
    const now = windText(s.wind_now), next = s.wind_to_come.map(eventText);
    return { title, key: [now, ...next].join("|"),
             lines: [now, ...next.map((t) => ACV.el("div", { class: "to-come" }, t))] };
  }

  // What the token may do: the instructor everything; the trainee token reads the sessions,
  // their tracks, and creates sessions (as the trainee page does); no token: nothing.
  function applyRole(r, why) {
    role = r;
    for (const e of document.querySelectorAll(".needs-role")) e.hidden = !r;
    for (const e of document.querySelectorAll(".instructor-only")) e.hidden = r !== "instructor";
    const n = $("role-notice");
    n.replaceChildren();
    if (r === "instructor") { n.hidden = true; return; }
    n.hidden = false;
    if (r === "trainee") {
      const trainee = `/trainee?token=${encodeURIComponent(token)}`;
      n.append("This page was opened with the trainee token. Changing the wind and deleting sessions need the " +
        "instructor token: open the instructor link the server printed. With this token you can see the " +
        "sessions, download their tracks and create sessions; to steer a craft open ",
        ACV.el("a", { href: trainee }, "the trainee page"), ".");
      $("status").textContent = "trainee token"; $("status").className = "status warn";
    } else {
      n.append(why || "This token is not valid: open the instructor link the server printed (it carries ?token=...).");
      $("status").textContent = "bad token"; $("status").className = "status bad";
    }
  }

  async function checkRole() {
    if (!token) {
      applyRole(null, "No token: open the instructor link the server printed (it carries ?token=...).");
      return false;
    }
    try {
      applyRole((await call("/api/whoami")).role);
      return true;
    } catch (e) {
      if (e.status === 401 || e.status === 403) { applyRole(null); return false; }
      $("status").textContent = "offline"; $("status").className = "status bad";
      return false;
    }
  }

  // The table is updated in place (rows kept by session id), not rebuilt every second: a click
  // on "delete" or "track" must not land on a row that was just replaced.
  const rows = new Map();      // session id -> {tr, cells, windKey}
  function newRow(s) {
    const radio = ACV.el("input", { type: "radio", name: "sel", value: s.id });
    radio.checked = s.id === selected;
    radio.addEventListener("change", () => { selected = s.id; document.querySelector("input[name=target][value=selected]").checked = true;
      chart.highlight(s.id); });
    const del = ACV.el("button", { class: "danger", title: "end this session" }, "delete");
    del.addEventListener("click", async () => {
      try { await call(`/api/sessions/${s.id}`, { method: "DELETE" }); clearError(); log(`deleted ${s.name}`); refresh(); }
      catch (e) { showError(e.message); }
    });
    const cells = { t: ACV.el("td"), speed: ACV.el("td"), heading: ACV.el("td"), drift: ACV.el("td"),
                    wind: ACV.el("td", { class: "wind" }), watchers: ACV.el("td") };
    const tr = ACV.el("tr", { "data-id": s.id }, ACV.el("td", {}, radio), ACV.el("td", { title: s.id }, s.name),
      cells.t, cells.speed, cells.heading, cells.drift, cells.wind, cells.watchers,
      ACV.el("td", {}, ACV.el("a", { class: "track", href: `/api/sessions/${s.id}/track.csv?token=${encodeURIComponent(token)}`,
        download: `track-${s.id}.csv`, title: "the session's track (10 Hz, trial-log CSV) for the debrief or as a trial" }, "track"), " ", del));
    return { tr, cells, del, windKey: null };
  }
  function renderSessions(list) {
    const tb = $("sessions");
    const ids = new Set(list.map((s) => s.id));
    for (const [id, r] of rows) if (!ids.has(id)) { r.tr.remove(); rows.delete(id); }
    for (const tr of [...tb.children]) if (!tr.dataset.id) tr.remove();      // the "no sessions" row
    if (!list.length) tb.append(ACV.el("tr", {}, ACV.el("td", { colspan: "9" }, "no sessions")));
    let prev = null;
    for (const s of list) {
      let r = rows.get(s.id);
      if (!r) { r = newRow(s); rows.set(s.id, r); }
      const want = prev ? prev.nextSibling : tb.firstChild;        // keep the server's order
      if (r.tr !== want) tb.insertBefore(r.tr, want);
      prev = r.tr;
      const st = s.state, c = r.cells;
      c.t.textContent = ACV.fmt(st.t_s, 0); c.speed.textContent = ACV.fmt(st.speed_kn);
      c.heading.textContent = ACV.fmt(st.heading_deg); c.drift.textContent = ACV.signed(st.drift_deg);
      c.watchers.textContent = String(s.watchers);
      r.del.hidden = role !== "instructor";
      const w = windCell(s);
      c.wind.title = w.title;
      if (w.key !== r.windKey) { c.wind.replaceChildren(...w.lines); r.windKey = w.key; }
    }
  }

  async function refresh() {
    if (!role && !(await checkRole())) return;
    let list;
    try {
      list = await call("/api/sessions");
      if (role === "instructor") { $("status").textContent = "connected"; $("status").className = "status ok"; }
    } catch (e) {
      if (e.status === 401 || e.status === 403) { role = null; await checkRole(); return; }   // tokens changed
      $("status").textContent = "offline"; $("status").className = "status bad";
      return;
    }
    renderSessions(list);
    chart.sessions(list);
    try {
      const h = await ACV.api("/api/health");
      const l = h.loop.lateness_ms;
      $("health").textContent = `${h.sessions} sessions · tick lateness p99 ${ACV.fmt(l.p99, 2)} ms · overruns ${h.loop.overruns}`;
    } catch (e) { /* ignore */ }
  }

  function target() {
    const t = document.querySelector("input[name=target]:checked").value;
    if (t === "selected") {
      if (!selected) throw new Error("tick a session in the table first");
      return selected;
    }
    return null;
  }

  async function applyWind(w) {
    try {
      const sid = target();
      await call(sid ? `/api/sessions/${sid}/wind` : "/api/wind", { method: "PUT", body: w });
      clearError();
      log(`wind ${windText(w)} -> ${sid ? "one session" : "all sessions"}`);
      refresh();
    } catch (e) { showError(e.message); }
  }

  for (const b of document.querySelectorAll(".presets button")) {
    b.addEventListener("click", () => {
      const g = $("gusts").checked;
      applyWind({ speed_mps: +b.dataset.speed, from_deg: +b.dataset.from, gust_speed_mps: g ? 1 : 0, gust_dir_deg: g ? 5 : 0 });
    });
  }
  const num = (id) => Number($(id).value);
  const customWind = () => ({ speed_mps: num("w-speed"), from_deg: num("w-from"), gust_speed_mps: num("w-gs"), gust_dir_deg: num("w-gd") });
  $("apply-wind").addEventListener("click", () => applyWind(customWind()));
  $("apply-scenario").addEventListener("click", async () => {
    const body = { wind: customWind(), events: [{ after_s: num("e-after"), kind: $("e-kind").value,
      ramp_s: $("e-kind").value === "ramp" ? num("e-ramp") : 0, speed_mps: num("e-speed"), from_deg: num("e-from") }] };
    try {
      const sid = target();
      await call(sid ? `/api/sessions/${sid}/scenario` : "/api/scenario", { method: "POST", body });
      clearError();
      log(`scenario -> ${sid ? "one session" : "all sessions"}`);
      refresh();
    } catch (e) { showError(e.message); }
  });
  $("create").addEventListener("click", async () => {
    const body = { speed_kn: num("n-speed"), heading_deg: num("n-heading") };
    if ($("n-name").value.trim()) body.name = $("n-name").value.trim();
    try {
      const s = await call("/api/sessions", { method: "POST", body });
      const link = `${location.origin}/trainee?session=${s.id}&control=${encodeURIComponent(s.control_token)}`;
      $("created").replaceChildren("Trainee link for ", ACV.el("b", {}, s.name), ": ", ACV.el("a", { href: link, target: "_blank" }, link));
      clearError();
      log(`created ${s.name}`);
      refresh();
    } catch (e) { showError(e.message); }
  });

  // The chart of every craft (static/chart.js), fed by the session list above; the session ticked
  // in the table is drawn in magenta with its track.
  const chart = ACVChart.create($("chart"), { fit: true, zoomIn: $("c-zoom-in"), zoomOut: $("c-zoom-out"),
    orient: $("c-orient"), range: $("c-range") });
  window.ACVInstructor = { chart: () => chart.info(), selected: () => selected };

  async function start() {
    await checkRole();
    try {
      const cfg = await ACV.api("/api/config");
      if (cfg.viser_port) $("view").src = ACV.viewerUrl(cfg.viser_port);
    } catch (e) { showError(e.message); }
    refresh();
    setInterval(refresh, 1000);
  }
  start();
})();
