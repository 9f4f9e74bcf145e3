// Trainee page: create (or continue) a session, steer it over the WebSocket, show the HUD.
// URL: /trainee?token=<trainee token>  or  /trainee?session=<id>&control=<control token>
"use strict";
(() => {
  const P = ACV.params;
  const token = P.get("token");
  const $ = (id) => document.getElementById(id);
  const RUDDER_STEP = 5, RUDDER_MAX = 30, PITCH_STEP = 0.1, BOW_STEP = 0.25;
  let sessionId = P.get("session"), control = P.get("control");
  let ws = null, retry = 0, ended = false, seq = 0;
  const cmd = { rudder_deg: 0, pitch_port: 1, pitch_stbd: 1, bow_thruster: 0 };
  let haveCmd = false;

  function message(text) {
    const m = $("msg");
    m.textContent = text;
    m.style.display = text ? "block" : "none";
  }
  function setStatus(text, ok) {
    const s = $("status");
    s.textContent = text;
    s.className = "status " + (ok === true ? "ok" : ok === false ? "bad" : "");
  }

  async function ensureSession() {
    if (sessionId && !control) control = localStorage.getItem("acv-control-" + sessionId);
    if (sessionId && control) return;
    if (!token) throw new Error("open the trainee link the server printed (it carries ?token=...)");
    const name = P.get("name") || localStorage.getItem("acv-name") || undefined;
    const s = await ACV.api("/api/sessions", { method: "POST", token, body: name ? { name } : {} });
    sessionId = s.id; control = s.control_token;
    localStorage.setItem("acv-control-" + sessionId, control);
    const q = new URLSearchParams(location.search);
    q.set("session", sessionId);
    history.replaceState(null, "", location.pathname + "?" + q.toString());
  }

  function send(obj) {
    if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj));
  }
  function sendCommand() {
    if (!haveCmd) return;
    seq += 1;
    send({ type: "command", seq, ...cmd });
  }
  const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));
  const round2 = (v) => Math.round(v * 100) / 100;
  const actions = {
    left: () => { cmd.rudder_deg = clamp(cmd.rudder_deg - RUDDER_STEP, -RUDDER_MAX, RUDDER_MAX); },
    right: () => { cmd.rudder_deg = clamp(cmd.rudder_deg + RUDDER_STEP, -RUDDER_MAX, RUDDER_MAX); },
    centre: () => { cmd.rudder_deg = 0; },
    pitchUp: () => { cmd.pitch_port = cmd.pitch_stbd = round2(clamp(Math.max(cmd.pitch_port, cmd.pitch_stbd) + PITCH_STEP, -1, 1)); },
    pitchDown: () => { cmd.pitch_port = cmd.pitch_stbd = round2(clamp(Math.min(cmd.pitch_port, cmd.pitch_stbd) - PITCH_STEP, -1, 1)); },
    bowPort: () => { cmd.bow_thruster = round2(clamp(cmd.bow_thruster - BOW_STEP, -1, 1)); },
    bowStbd: () => { cmd.bow_thruster = round2(clamp(cmd.bow_thruster + BOW_STEP, -1, 1)); },
  };
  function act(name) { actions[name](); sendCommand(); }

  const KEYS = { ArrowLeft: "left", a: "left", A: "left", ArrowRight: "right", d: "right", D: "right",
    ArrowUp: "pitchUp", w: "pitchUp", W: "pitchUp", ArrowDown: "pitchDown", s: "pitchDown", S: "pitchDown",
    c: "centre", C: "centre", " ": "centre", q: "bowPort", Q: "bowPort", e: "bowStbd", E: "bowStbd" };
  window.addEventListener("keydown", (ev) => {
    const a = KEYS[ev.key];
    if (!a || ev.target.tagName === "INPUT") return;
    ev.preventDefault();
    act(a);
  });
  for (const [id, a] of [["b-left", "left"], ["b-right", "right"], ["b-centre", "centre"], ["b-pitch-up", "pitchUp"],
    ["b-pitch-down", "pitchDown"], ["b-bow-port", "bowPort"], ["b-bow-stbd", "bowStbd"]]) {
    $(id).addEventListener("click", () => act(a));
  }

  // Gamepad: left stick x = rudder, right stick y (or left stick y) = pitch, bumpers = bow thruster.
  let lastPad = "";
  function pollGamepad() {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    const gp = pads && Array.from(pads).find((p) => p && p.connected);
    if (gp && haveCmd) {
      const dead = (v) => (Math.abs(v) < 0.08 ? 0 : v);
      const ax = gp.axes;
      const rud = Math.round(dead(ax[0] || 0) * RUDDER_MAX);
      const pitch = round2(-dead((ax.length > 3 ? ax[3] : ax[1]) || 0));
      const bow = (gp.buttons[5] && gp.buttons[5].pressed ? 1 : 0) - (gp.buttons[4] && gp.buttons[4].pressed ? 1 : 0);
      const key = `${rud}|${pitch}|${bow}`;
      if (key !== lastPad) {
        lastPad = key;
        cmd.rudder_deg = rud; cmd.pitch_port = cmd.pitch_stbd = pitch; cmd.bow_thruster = bow;
        sendCommand();
      }
      $("gamepad").textContent = "gamepad: " + gp.id.slice(0, 30);
    }
  }
  window.addEventListener("gamepadconnected", () => { $("gamepad").textContent = "gamepad connected"; });
  setInterval(pollGamepad, 50);

  function showState(s) {
    const f = ACV.fmt;
    $("h-speed").textContent = f(s.speed_kn, 1);
    $("h-heading").textContent = f(s.heading_deg, 1);
    $("h-rudder").textContent = f(s.rudder_deg, 1);
    $("h-rudder-cmd").textContent = f(s.rudder_cmd_deg, 0);
    $("h-pitch").textContent = `${f(s.pitch_port, 2)} / ${f(s.pitch_stbd, 2)}`;
    $("h-bow").textContent = f(s.bow_thruster, 2);
    $("h-drift").textContent = f(s.drift_deg, 1);
    $("h-r").textContent = f(s.r_degps, 2);
    $("h-wind").textContent = f(s.wind_speed_mps, 1);
    $("h-wind-from").textContent = f(s.wind_from_deg, 0);
    $("h-t").textContent = f(s.t_s, 1);
    if (!haveCmd) {      // start from the server's command (e.g. after a reconnection)
      cmd.rudder_deg = s.rudder_cmd_deg; cmd.pitch_port = s.pitch_port_cmd;
      cmd.pitch_stbd = s.pitch_stbd_cmd; cmd.bow_thruster = s.bow_thruster_cmd;
      haveCmd = true;
    }
  }

  function connect() {
    ws = new WebSocket(ACV.wsUrl(`/ws/sessions/${encodeURIComponent(sessionId)}`));
    ws.onopen = () => { ws.send(JSON.stringify({ type: "auth", token: control })); };
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.type === "state") showState(m);
      else if (m.type === "hello") { retry = 0; haveCmd = false; setStatus(m.role === "control" ? "connected" : "watching", true); $("craft").textContent = m.name; message(""); }
      else if (m.type === "error") message(m.detail);
      else if (m.type === "ended") { ended = true; message("Session ended: " + m.detail); }
    };
    ws.onclose = (ev) => {
      setStatus("disconnected", false);
      if (ended || ev.code === 4404 || ev.code === 4410 || ev.code === 4401) {
        message(ev.code === 4401 ? "not allowed: " + ev.reason : ev.reason || "session ended");
        if (ev.code !== 4401) { localStorage.removeItem("acv-control-" + sessionId); }
        return;
      }
      retry = Math.min(retry + 1, 6);
      setTimeout(connect, 250 * 2 ** retry);   // the session lives on: reconnect and continue
    };
  }

  async function start() {
    try {
      await ensureSession();
      const tr = $("track");
      tr.href = `/api/sessions/${encodeURIComponent(sessionId)}/track.csv?control=${encodeURIComponent(control)}`;
      tr.download = `track-${sessionId}.csv`;
      tr.hidden = false;
      const cfg = await ACV.api("/api/config");
      if (cfg.viser_port) $("view").src = ACV.viewerUrl(cfg.viser_port, sessionId);
      connect();
    } catch (e) {
      setStatus("error", false);
      message(e.message);
    }
  }
  start();
})();
