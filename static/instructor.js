// Instructor page: all sessions, wind presets and scenarios for one or all, create/delete.
// URL: /instructor?token=<instructor token>
"use strict";
(() => {
  const token = ACV.params.get("token");
  const $ = (id) => document.getElementById(id);
  let selected = null;

  function log(text) {
    const l = $("log");
    l.textContent = `${new Date().toLocaleTimeString()} ${text}\n` + l.textContent.slice(0, 3000);
  }
  const call = (path, opts = {}) => ACV.api(path, { ...opts, token });

  function windText(w) {
    let t = w.speed_mps > 0 ? `${ACV.fmt(w.speed_mps)} m/s from ${ACV.fmt(w.from_deg, 0)}°` : "calm";
    if (w.gust_speed_mps || w.gust_dir_deg) t += ` ±${w.gust_speed_mps} m/s ±${w.gust_dir_deg}°`;
    if (w.events && w.events.length) t += ` +${w.events.length} event(s)`;
    return t;
  }

  async function refresh() {
    let list;
    try {
      list = await call("/api/sessions");
      $("status").textContent = "connected"; $("status").className = "status ok";
    } catch (e) {
      $("status").textContent = e.status === 401 || e.status === 403 ? "bad token" : "offline";
      $("status").className = "status bad";
      return;
    }
    const tb = $("sessions");
    tb.replaceChildren();
    if (!list.length) tb.append(ACV.el("tr", {}, ACV.el("td", { colspan: "9" }, "no sessions")));
    for (const s of list) {
      const st = s.state;
      const radio = ACV.el("input", { type: "radio", name: "sel", value: s.id });
      radio.checked = s.id === selected;
      radio.addEventListener("change", () => { selected = s.id; document.querySelector("input[name=target][value=selected]").checked = true; });
      const del = ACV.el("button", { class: "danger", title: "end this session" }, "delete");
      del.addEventListener("click", async () => {
        try { await call(`/api/sessions/${s.id}`, { method: "DELETE" }); log(`deleted ${s.name}`); refresh(); }
        catch (e) { log(e.message); }
      });
      tb.append(ACV.el("tr", {}, ACV.el("td", {}, radio), ACV.el("td", { title: s.id }, s.name),
        ACV.el("td", {}, ACV.fmt(st.t_s, 0)), ACV.el("td", {}, ACV.fmt(st.speed_kn)),
        ACV.el("td", {}, ACV.fmt(st.heading_deg)), ACV.el("td", {}, ACV.fmt(st.drift_deg)),
        ACV.el("td", {}, windText(s.wind)), ACV.el("td", {}, String(s.watchers)),
        ACV.el("td", {}, ACV.el("a", { class: "track", href: `/api/sessions/${s.id}/track.csv?token=${encodeURIComponent(token)}`,
          download: `track-${s.id}.csv`, title: "the session's track (10 Hz, trial-log CSV) for the debrief or as a trial" }, "track"), " ", del)));
    }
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
      log(`wind ${windText(w)} -> ${sid ? "one session" : "all sessions"}`);
      refresh();
    } catch (e) { log(e.message); }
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
      log(`scenario -> ${sid ? "one session" : "all sessions"}`);
      refresh();
    } catch (e) { log(e.message); }
  });
  $("create").addEventListener("click", async () => {
    const body = { speed_kn: num("n-speed"), heading_deg: num("n-heading") };
    if ($("n-name").value.trim()) body.name = $("n-name").value.trim();
    try {
      const s = await call("/api/sessions", { method: "POST", body });
      const link = `${location.origin}/trainee?session=${s.id}&control=${encodeURIComponent(s.control_token)}`;
      $("created").replaceChildren("Trainee link for ", ACV.el("b", {}, s.name), ": ", ACV.el("a", { href: link, target: "_blank" }, link));
      log(`created ${s.name}`);
      refresh();
    } catch (e) { log(e.message); }
  });

  async function start() {
    if (!token) { log("open the instructor link the server printed (it carries ?token=...)"); }
    try {
      const cfg = await ACV.api("/api/config");
      if (cfg.viser_port) $("view").src = ACV.viewerUrl(cfg.viser_port, null);
    } catch (e) { log(e.message); }
    refresh();
    setInterval(refresh, 1000);
  }
  start();
})();
