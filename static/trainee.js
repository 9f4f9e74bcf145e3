// Trainee page: the own session (created once, then found again), steered over the WebSocket like
// a helm, with a conning display drawn in SVG, the 3D view (viser, in an iframe) or a chart.
// URL: /trainee?token=<trainee token>[&exercise=<id>]  or  /trainee?session=<id>&control=<control token>
"use strict";
(() => {
  const P = ACV.params;
  const token = P.get("token");
  const $ = (id) => document.getElementById(id);
  const NS = "http://www.w3.org/2000/svg";
  // The helm. A key down moves the command one notch at once (a tap); a key held moves it at a
  // steady rate from the key down until released (key auto-repeat is ignored). The LCAC's air rudders are
  // driven at 12 deg/s (sim.integrate.Actuators); the held-key rate of 10 deg/s stays below it,
  // so the actual rudder follows the command without lagging behind, and hard over (30 deg) takes
  // 3 s. (A ship's SOLAS steering gear is far slower: 35 deg one side to 30 deg the other in 28 s,
  // 2.3 deg/s.) Pitch: 25 %/s held (the pitch actuators move at 50 %/s), notch 10 %; bow
  // thruster: 50 %/s held, notch 25 %.
  const HELM = {
    rudder_deg: { rate: 10, notch: 5, lo: -30, hi: 30 },
    pitch: { rate: 0.25, notch: 0.1, lo: -1, hi: 1 },
    bow_thruster: { rate: 0.5, notch: 0.25, lo: -1, hi: 1 },
  };
  const RAMP_MS = 40, RUDDER_MAX = 30;
  const HUMP_KN = 16.5, HUMP_BAND = [14.2, 19.2];   // Fr 0.56 on the 23.5 m cushion (docs/model.md); Fr 0.48-0.65
  const SESSION_KEY = "acv-trainee-session";       // {id, control} of the last session of this browser
  let sessionId = P.get("session"), control = P.get("control");
  let ws = null, retry = 0, renewals = 0, endedDetail = null, renewedNote = null, ended = false, seq = 0, last = null, viewMode = "3d", viserPort = null;
  const cmd = { rudder_deg: 0, pitch_port: 1, pitch_stbd: 1, bow_thruster: 0 };
  let haveCmd = false, lastPred = null;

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

  // -- the session: the one of the URL, else the one this tab had, else a new one ------------
  // Control tokens are kept per tab (sessionStorage), never site-wide (localStorage): a page of
  // this origin in another tab, or a script that got into one, cannot read them. A reload, or the
  // printed link opened again in the same tab, finds the session; another tab makes its own.
  const store = window.sessionStorage;
  for (const k of Object.keys(localStorage)) {      // what older versions kept site-wide
    if (k === SESSION_KEY || k.startsWith("acv-control-")) localStorage.removeItem(k);
  }
  let fromStore = false;                             // the session came from this tab's storage
  let linkStartsExercise = !!(P.get("exercise") && !P.get("session"));   // once per page load
  function remember() {
    store.setItem(SESSION_KEY, JSON.stringify({ id: sessionId, control }));
    const q = new URLSearchParams(location.search);
    q.set("session", sessionId);
    q.delete("control");                             // the token stays out of the address bar and history
    history.replaceState(null, "", location.pathname + "?" + q.toString());
  }
  function forget() {
    if (!sessionId) return;
    try {
      const s = JSON.parse(store.getItem(SESSION_KEY) || "null");
      if (s && s.id === sessionId) store.removeItem(SESSION_KEY);
    } catch (e) { store.removeItem(SESSION_KEY); }
  }
  async function ensureSession(fresh = false) {
    if (fresh) { forget(); sessionId = null; control = null; }
    fromStore = false;
    // the exercise link (/trainee?token=...&exercise=ID, no session yet) always starts the
    // exercise, never continues this tab's earlier session (issue 23.4); once started, the
    // address carries its session, so a reload continues it
    if (linkStartsExercise) { fresh = true; linkStartsExercise = false; }
    if (!fresh && !control) {
      try {
        const s = JSON.parse(store.getItem(SESSION_KEY) || "null");
        if (s && s.id && s.control && (!sessionId || s.id === sessionId)) { sessionId = s.id; control = s.control; fromStore = true; }
      } catch (e) { /* ignore a bad entry */ }
    }
    if (sessionId && control) { remember(); return; }
    if (!token) throw new Error("open the trainee link the server printed (it carries ?token=...)");
    const name = P.get("name") || localStorage.getItem("acv-name") || undefined;
    const exercise = P.get("exercise") || undefined;       // /trainee?token=...&exercise=lane (docs/exercises.md)
    const s = await ACV.api("/api/sessions", { method: "POST", token, body: { ...(name ? { name } : {}), ...(exercise ? { exercise } : {}) } });
    sessionId = s.id; control = s.control_token;
    remember();
  }

  // -- commands ------------------------------------------------------------------------------
  function send(obj) {
    if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj));
  }
  let sentKey = "";
  function sendCommand(force = false) {
    if (!haveCmd) return;
    const c = { rudder_deg: Math.round(cmd.rudder_deg * 10) / 10, pitch_port: round3(cmd.pitch_port),
      pitch_stbd: round3(cmd.pitch_stbd), bow_thruster: round3(cmd.bow_thruster) };
    const key = JSON.stringify(c);
    if (key === sentKey && !force) return;
    sentKey = key;
    seq += 1;
    send({ type: "command", seq, ...c });
    drawCommand();
  }
  const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));
  const round3 = (v) => Math.round(v * 1000) / 1000;
  function getv(field) { return field === "pitch" ? (cmd.pitch_port + cmd.pitch_stbd) / 2 : cmd[field]; }
  function setv(field, v) {
    const h = HELM[field];
    v = clamp(v, h.lo, h.hi);
    if (field === "pitch") cmd.pitch_port = cmd.pitch_stbd = v; else cmd[field] = v;
  }
  function notch(v0, dir, n) {          // the next notch beyond v0 in the direction dir
    const k = v0 / n;
    return (dir > 0 ? Math.floor(k + 1e-6) + 1 : Math.ceil(k - 1e-6) - 1) * n;
  }

  // Held keys: action -> {field, dir, t0, v0, step}. The key's notch goes out at once, on key
  // down (not on key up: a tap's command must not wait for the finger to lift); a held key then
  // moves on at the steady rate, counted from the key down (the value is v0 + the larger of the
  // notch and rate * time held, so a hold is never less than a tap) until released. The ramp
  // runs on a timer (not animation frames, which wait for the renderer) and computes the value
  // from the time held, so its rate is steady.
  const held = new Map();
  let rampTimer = null;
  function heldValue(h, now) {
    return h.v0 + h.dir * Math.max(h.step, HELM[h.field].rate * (now - h.t0) / 1000);
  }
  function ramp() {
    const now = performance.now();
    for (const h of held.values()) setv(h.field, heldValue(h, now));
    sendCommand();
    if (!held.size) { clearInterval(rampTimer); rampTimer = null; }
  }
  function press(action, field, dir) {
    if (held.has(action) || !haveCmd) return;
    const v0 = getv(field);
    const h = { field, dir, t0: performance.now(), v0, step: Math.abs(notch(v0, dir, HELM[field].notch) - v0) };
    held.set(action, h);
    setv(field, heldValue(h, h.t0));
    sendCommand();
    if (!rampTimer) rampTimer = setInterval(ramp, RAMP_MS);
  }
  function release(action) {
    const h = held.get(action);
    if (!h) return;
    held.delete(action);
    setv(h.field, heldValue(h, performance.now()));
    sendCommand();
  }
  function releaseAll() { for (const a of Array.from(held.keys())) release(a); }
  const HOLDS = { left: ["rudder_deg", -1], right: ["rudder_deg", 1], pitchUp: ["pitch", 1], pitchDown: ["pitch", -1],
    bowPort: ["bow_thruster", -1], bowStbd: ["bow_thruster", 1] };
  const SETS = { centre: () => { cmd.rudder_deg = 0; }, stop: () => { setv("pitch", 0); } };
  const KEYS = { ArrowLeft: "left", a: "left", A: "left", ArrowRight: "right", d: "right", D: "right",
    ArrowUp: "pitchUp", w: "pitchUp", W: "pitchUp", ArrowDown: "pitchDown", s: "pitchDown", S: "pitchDown",
    c: "centre", C: "centre", " ": "centre", x: "stop", X: "stop", q: "bowPort", Q: "bowPort", e: "bowStbd", E: "bowStbd" };
  window.addEventListener("keydown", (ev) => {
    const a = KEYS[ev.key];
    if (!a || ev.target.tagName === "INPUT" || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    ev.preventDefault();
    if (ev.repeat) return;                          // auto-repeat: the hold is timed, not counted
    if (HOLDS[a]) press(a, ...HOLDS[a]);
    else if (haveCmd) { SETS[a](); sendCommand(); }
  });
  window.addEventListener("keyup", (ev) => { const a = KEYS[ev.key]; if (a && HOLDS[a]) release(a); });
  for (const [id, a] of [["b-left", "left"], ["b-right", "right"], ["b-pitch-up", "pitchUp"], ["b-pitch-down", "pitchDown"],
    ["b-bow-port", "bowPort"], ["b-bow-stbd", "bowStbd"]]) {
    const b = $(id);
    b.addEventListener("pointerdown", (ev) => { ev.preventDefault(); press(a, ...HOLDS[a]); });
    for (const e of ["pointerup", "pointerleave", "pointercancel"]) b.addEventListener(e, () => release(a));
  }
  $("b-centre").addEventListener("click", () => { if (haveCmd) { SETS.centre(); sendCommand(); } });
  $("b-stop").addEventListener("click", () => { if (haveCmd) { SETS.stop(); sendCommand(); } });
  for (const [id, field, scale] of [["in-rudder", "rudder_deg", 1], ["in-pitch", "pitch", 0.01]]) {
    $(id).addEventListener("change", (ev) => {
      const v = parseFloat(ev.target.value);
      if (isFinite(v) && haveCmd) { setv(field, v * scale); sendCommand(); }
    });
    $(id).addEventListener("keydown", (ev) => { if (ev.key === "Enter" || ev.key === "Escape") { ev.target.blur(); focusControls(); } });
  }

  // The keyboard stays with the controls: when the 3D view (an iframe) takes the focus (a click
  // in it), the page takes it back at once and says so; the mouse still turns the 3D camera.
  function focusControls() { $("conning").focus({ preventScroll: true }); }
  let noteTimer = null;
  function takeFocusBack() {
    if (document.activeElement !== $("view")) return;
    releaseAll();
    focusControls();
    const n = $("focusnote");
    n.hidden = false;
    clearTimeout(noteTimer);
    noteTimer = setTimeout(() => { n.hidden = true; }, 2500);
  }
  // on the window's blur (the frame gets the focus a moment later), and every 250 ms besides
  window.addEventListener("blur", () => { for (const ms of [0, 50, 150, 400]) setTimeout(takeFocusBack, ms); });
  setInterval(takeFocusBack, 250);

  // Gamepad: left stick x = rudder, right stick y (or left stick y) = pitch, bumpers = bow thruster.
  let lastPad = "";
  function pollGamepad() {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    const gp = pads && Array.from(pads).find((p) => p && p.connected);
    if (gp && haveCmd) {
      const dead = (v) => (Math.abs(v) < 0.08 ? 0 : v);
      const ax = gp.axes;
      const rud = Math.round(dead(ax[0] || 0) * RUDDER_MAX);
      const pitch = Math.round(-dead((ax.length > 3 ? ax[3] : ax[1]) || 0) * 100) / 100;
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

  // -- the conning display (SVG, built once, attributes updated per state) --------------------
  function svg(parent, tag, attrs = {}, text) {
    const e = document.createElementNS(NS, tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    parent.appendChild(e);
    return e;
  }
  const rad = (d) => d * Math.PI / 180;
  const G = {};
  function buildCompass() {
    const s = $("g-compass");
    svg(s, "circle", { r: 97, fill: "#0d2230", stroke: "#3d6580", "stroke-width": 2 });
    const card = G.card = svg(s, "g");
    for (let d = 0; d < 360; d += 5) {
      const long = d % 30 === 0, mid = d % 10 === 0;
      const r1 = 94, r0 = long ? 80 : mid ? 85 : 89;
      svg(card, "line", { x1: 0, y1: -r0, x2: 0, y2: -r1, stroke: "#9bc", "stroke-width": long ? 2 : 1, transform: `rotate(${d})` });
      if (long) {
        const lbl = { 0: "N", 90: "E", 180: "S", 270: "W" }[d] || String(d / 10).padStart(2, "0");
        svg(card, "text", { x: 0, y: -66, "text-anchor": "middle", "dominant-baseline": "middle", "font-size": lbl.length === 1 ? 15 : 12,
          transform: `rotate(${d})`, fill: d === 0 ? "#f88" : "#cde" }, lbl);
      }
    }
    G.cog = svg(card, "path", { d: "M0,-94 L-7,-78 L7,-78 Z", fill: "#3ddc84", stroke: "#0b1822" });
    G.windT = svg(card, "path", { d: "M0,-28 L-5,-40 L-1.5,-40 L-1.5,-52 L1.5,-52 L1.5,-40 L5,-40 Z", fill: "#6cf" });
    svg(s, "path", { d: "M0,-20 L9,12 L0,6 L-9,12 Z", fill: "#ffcf4a", stroke: "#0b1822" });    // own ship
    svg(s, "line", { x1: 0, y1: -100, x2: 0, y2: -78, stroke: "#ffcf4a", "stroke-width": 3 });  // lubber line
    G.hdg = svg(s, "text", { x: 0, y: 32, "text-anchor": "middle", "font-size": 20, "font-weight": 700, fill: "#fff" }, "–");
    G.cogTxt = svg(s, "text", { x: 0, y: 50, "text-anchor": "middle", "font-size": 12, fill: "#3ddc84" }, "");
  }
  function buildWind() {
    const s = $("g-wind");
    svg(s, "circle", { r: 97, fill: "#0d2230", stroke: "#3d6580", "stroke-width": 2 });
    for (let d = 0; d < 360; d += 30) svg(s, "line", { x1: 0, y1: -86, x2: 0, y2: -96, stroke: "#9bc", transform: `rotate(${d})` });
    svg(s, "text", { x: -60, y: -70, "font-size": 11, fill: "#f66" }, "port");
    svg(s, "text", { x: 38, y: -70, "font-size": 11, fill: "#3ddc84" }, "stbd");
    svg(s, "path", { d: "M0,-26 C9,-18 10,-4 10,22 L-10,22 C-10,-4 -9,-18 0,-26 Z", fill: "#ffcf4a", stroke: "#0b1822" });
    const arrow = "M0,-38 L-8,-56 L-2.5,-56 L-2.5,-92 L2.5,-92 L2.5,-56 L8,-56 Z";   // pointing where it blows
    G.relT = svg(s, "path", { d: arrow, fill: "#6cf" });
    G.relA = svg(s, "path", { d: arrow, fill: "#ff9f43", transform: "scale(0.8)" });
    svg(s, "text", { x: 0, y: 50, "text-anchor": "middle", "font-size": 11, fill: "#6cf" }, "true");
    svg(s, "text", { x: 0, y: 64, "text-anchor": "middle", "font-size": 11, fill: "#ff9f43" }, "apparent");
  }
  const RK = 2.0;                   // rudder indicator: degrees of needle per degree of rudder
  function buildRudder() {
    const s = $("g-rudder");
    const R = 72, arc = (a) => [R * Math.sin(rad(a * RK)), R * Math.cos(rad(a * RK)) - 4];
    const [x0, y0] = arc(-30), [x1, y1] = arc(30);
    svg(s, "path", { d: `M${x0},${y0} A${R},${R} 0 0 0 ${x1},${y1}`, fill: "none", stroke: "#3d6580", "stroke-width": 10 });
    const [xm, ym] = arc(0);
    svg(s, "path", { d: `M${x0},${y0} A${R},${R} 0 0 0 ${xm},${ym}`, fill: "none", stroke: "#a33", "stroke-width": 4 });
    svg(s, "path", { d: `M${xm},${ym} A${R},${R} 0 0 0 ${x1},${y1}`, fill: "none", stroke: "#2a8a4a", "stroke-width": 4 });
    for (let a = -30; a <= 30; a += 5) {
      const [x, y] = arc(a), [xi, yi] = [x * 0.86, (y + 4) * 0.86 - 4];
      svg(s, "line", { x1: xi, y1: yi, x2: x, y2: y, stroke: Math.abs(a) === 30 ? "#f55" : "#9bc", "stroke-width": Math.abs(a) === 30 ? 3 : 1 });
      if (a % 10 === 0) svg(s, "text", { x: x * 1.2, y: (y + 4) * 1.2 - 2, "text-anchor": "middle", "font-size": 10 }, String(Math.abs(a)));
    }
    svg(s, "text", { x: -142, y: 8, "font-size": 10, fill: "#f66" }, "PORT");
    svg(s, "text", { x: 112, y: 8, "font-size": 10, fill: "#3ddc84" }, "STBD");
    svg(s, "text", { x: -142, y: 80, "font-size": 9, fill: "#9bc" }, "limit ±30°");
    G.rudCmd = svg(s, "path", { d: `M0,${R - 4 + 2} L-7,${R - 4 + 14} L7,${R - 4 + 14} Z`, fill: "none", stroke: "#ffcf4a", "stroke-width": 2 });
    G.rudAct = svg(s, "line", { x1: 0, y1: -4, x2: 0, y2: R - 10, stroke: "#fff", "stroke-width": 4, "stroke-linecap": "round" });
    svg(s, "circle", { cx: 0, cy: -4, r: 5, fill: "#fff" });
    const pick = (ev) => {
      const pt = s.createSVGPoint(); pt.x = ev.clientX; pt.y = ev.clientY;
      const p = pt.matrixTransform(s.getScreenCTM().inverse());
      const a = Math.atan2(p.x, p.y + 4) * 180 / Math.PI / RK;
      if (haveCmd) { setv("rudder_deg", Math.round(a)); sendCommand(); }
    };
    let dragging = false;
    s.addEventListener("pointerdown", (ev) => { dragging = true; s.setPointerCapture(ev.pointerId); pick(ev); });
    s.addEventListener("pointermove", (ev) => { if (dragging) pick(ev); });
    s.addEventListener("pointerup", () => { dragging = false; focusControls(); });
  }
  const SPD_MAX = 45, sx = (kn) => 8 + 284 * clamp(kn, 0, SPD_MAX) / SPD_MAX;
  function buildSpeed() {
    const s = $("g-speed");
    svg(s, "rect", { x: 8, y: 6, width: 284, height: 14, fill: "#0d2230", stroke: "#3d6580" });
    svg(s, "rect", { x: sx(HUMP_BAND[0]), y: 6, width: sx(HUMP_BAND[1]) - sx(HUMP_BAND[0]), height: 14, fill: "#6b4a1c" });
    svg(s, "line", { x1: sx(HUMP_KN), y1: 4, x2: sx(HUMP_KN), y2: 22, stroke: "#f3a53a", "stroke-width": 2 });
    svg(s, "text", { x: sx(HUMP_KN), y: 15, "text-anchor": "middle", "font-size": 8, fill: "#fda" }, "hump");
    for (let k = 0; k <= SPD_MAX; k += 5) {
      svg(s, "line", { x1: sx(k), y1: 20, x2: sx(k), y2: 25, stroke: "#9bc" });
      if (k % 10 === 0) svg(s, "text", { x: sx(k), y: 35, "text-anchor": "middle", "font-size": 9 }, String(k));
    }
    svg(s, "text", { x: 292, y: 45, "text-anchor": "end", "font-size": 8, fill: "#9bc" }, "kn");
    G.sog = svg(s, "path", { d: "M0,6 L-6,0 L6,0 Z", fill: "#3ddc84" });
    G.sogBar = svg(s, "rect", { x: 8, y: 9, width: 0, height: 8, fill: "#3ddc84", opacity: 0.75 });
    G.air = svg(s, "path", { d: "M0,20 L-6,27 L6,27 Z", fill: "#ff9f43" });
    svg(s, "text", { x: 8, y: 45, "font-size": 8, fill: "#3ddc84" }, "▼ over ground");
    svg(s, "text", { x: 90, y: 45, "font-size": 8, fill: "#ff9f43" }, "▲ through the air");
    svg(s, "text", { x: 200, y: 45, "font-size": 8, fill: "#fda" }, "hump band");
  }
  const ROT_MAX = 3, rx = (r) => 140 * clamp(r, -ROT_MAX, ROT_MAX) / ROT_MAX;
  function buildRot() {
    const s = $("g-rot");
    svg(s, "rect", { x: -140, y: 4, width: 280, height: 12, fill: "#0d2230", stroke: "#3d6580" });
    for (let r = -ROT_MAX; r <= ROT_MAX; r += 0.5) {
      svg(s, "line", { x1: rx(r), y1: 16, x2: rx(r), y2: Number.isInteger(r) ? 21 : 19, stroke: "#9bc" });
      if (Number.isInteger(r)) svg(s, "text", { x: rx(r), y: 29, "text-anchor": "middle", "font-size": 8 }, String(Math.abs(r)));
    }
    G.rot = svg(s, "rect", { x: 0, y: 5, width: 0, height: 10, fill: "#3ddc84" });
    svg(s, "line", { x1: 0, y1: 2, x2: 0, y2: 18, stroke: "#fff", "stroke-width": 1.5 });
    svg(s, "text", { x: -148, y: 14, "font-size": 8, fill: "#f66" }, "P");
    svg(s, "text", { x: 143, y: 14, "font-size": 8, fill: "#3ddc84" }, "S");
  }
  const py = (p) => 60 - 50 * clamp(p, -1, 1);
  function buildPitch() {
    const s = $("g-pitch");
    G.pitch = [];
    for (const [i, x, lbl] of [[0, 30, "port"], [1, 92, "stbd"]]) {
      svg(s, "rect", { x, y: 10, width: 20, height: 100, fill: "#0d2230", stroke: "#3d6580" });
      const bar = svg(s, "rect", { x: x + 2, y: 60, width: 16, height: 0, fill: "#3ddc84" });
      const mk = svg(s, "path", { d: "M0,0 L-7,-5 L-7,5 Z", fill: "#ffcf4a", transform: `translate(${x},60)` });
      svg(s, "text", { x: x + 10, y: 120, "text-anchor": "middle", "font-size": 9 }, lbl);
      G.pitch.push({ bar, mk, x });
    }
    for (const p of [-1, -0.5, 0, 0.5, 1]) {
      svg(s, "line", { x1: 52, y1: py(p), x2: 90, y2: py(p), stroke: p === 0 ? "#fff" : "#456", "stroke-dasharray": p === 0 ? "" : "2 3" });
      svg(s, "text", { x: 71, y: py(p) - 2, "text-anchor": "middle", "font-size": 8 }, `${Math.round(Math.abs(p) * 100)}`);
    }
    svg(s, "text", { x: 2, y: 14, "font-size": 8, fill: "#3ddc84" }, "ahead");
    svg(s, "text", { x: 2, y: 110, "font-size": 8, fill: "#f66" }, "astern");
    const pick = (ev) => {
      const pt = s.createSVGPoint(); pt.x = ev.clientX; pt.y = ev.clientY;
      const p = pt.matrixTransform(s.getScreenCTM().inverse());
      if (haveCmd) { setv("pitch", Math.round((60 - p.y) / 50 * 20) / 20); sendCommand(); }
    };
    let dragging = false;
    s.addEventListener("pointerdown", (ev) => { dragging = true; s.setPointerCapture(ev.pointerId); pick(ev); });
    s.addEventListener("pointermove", (ev) => { if (dragging) pick(ev); });
    s.addEventListener("pointerup", () => { dragging = false; focusControls(); });
  }
  const bx = (b) => 60 * clamp(b, -1, 1);
  function buildBow() {
    const s = $("g-bow");
    svg(s, "rect", { x: -62, y: 14, width: 124, height: 14, fill: "#0d2230", stroke: "#3d6580" });
    G.bow = svg(s, "rect", { x: 0, y: 16, width: 0, height: 10, fill: "#3ddc84" });
    G.bowCmd = svg(s, "path", { d: "M0,14 L-5,6 L5,6 Z", fill: "#ffcf4a" });
    svg(s, "line", { x1: 0, y1: 10, x2: 0, y2: 32, stroke: "#fff" });
    svg(s, "text", { x: -62, y: 44, "font-size": 9, fill: "#f66" }, "◀ port");
    svg(s, "text", { x: 62, y: 44, "text-anchor": "end", "font-size": 9, fill: "#3ddc84" }, "stbd ▶");
  }
  const pct = (v) => `${Math.round(Math.abs(v) * 100)} % ${v > 0.005 ? "ahead" : v < -0.005 ? "astern" : ""}`.trim();
  const signed = ACV.signed;
  function drawCommand() {
    G.rudCmd.setAttribute("transform", `rotate(${-cmd.rudder_deg * RK} 0 -4)`);
    G.pitch[0].mk.setAttribute("transform", `translate(${G.pitch[0].x},${py(cmd.pitch_port)})`);
    G.pitch[1].mk.setAttribute("transform", `translate(${G.pitch[1].x},${py(cmd.pitch_stbd)})`);
    G.bowCmd.setAttribute("transform", `translate(${bx(cmd.bow_thruster)},0)`);
  }
  function showState(s) {
    const f = ACV.fmt;
    last = s;
    $("h-speed").textContent = f(s.sog_kn ?? s.speed_kn, 1);
    $("h-air").textContent = f(s.air_speed_kn, 1);
    $("h-heading").textContent = f(s.heading_deg, 1);
    $("h-cog").textContent = f(s.cog_deg, 1);
    $("h-rudder").textContent = f(s.rudder_deg, 1);
    $("h-rudder-cmd").textContent = f(s.rudder_cmd_deg, 0);
    $("h-pitch").textContent = `${pct(s.pitch_port)} / ${pct(s.pitch_stbd)}`;
    $("h-bow").textContent = `${Math.round(Math.abs(s.bow_thruster) * 100)} % ${s.bow_thruster > 0.005 ? "stbd" : s.bow_thruster < -0.005 ? "port" : ""}`;
    $("h-drift").textContent = signed(s.drift_deg, 1);      // heading - course (docs/model.md)
    $("h-r").textContent = signed(s.r_degps, 2);
    $("h-rot-min").textContent = `(${signed(s.r_degps * 60, 0)}°/min)`;
    // directions 000-359 (relative ones clockwise from the bow); calm air has none: "calm"
    const calm = !(s.wind_speed_mps > 0.05), still = !(s.apparent_wind_mps > 0.05);
    $("h-wind").textContent = calm ? "calm" : f(s.wind_speed_mps, 1);
    $("h-wind-dir").hidden = calm;
    $("h-wind-from").textContent = ACV.deg360(s.wind_from_deg);
    $("h-wind-rel").textContent = ACV.deg360(s.wind_rel_deg);
    $("h-app").textContent = still ? "calm" : f(s.apparent_wind_mps, 1);
    $("h-app-dir").hidden = still;
    $("h-app-rel").textContent = ACV.deg360(s.apparent_wind_rel_deg);
    $("h-t").textContent = f(s.t_s, 1);
    // gauges
    G.card.setAttribute("transform", `rotate(${-s.heading_deg})`);
    G.cog.setAttribute("transform", `rotate(${s.cog_deg})`);
    G.windT.setAttribute("transform", `rotate(${s.wind_from_deg})`);
    G.windT.style.display = s.wind_speed_mps > 0.05 ? "" : "none";
    G.hdg.textContent = ACV.deg360(s.heading_deg) + "°";
    G.cogTxt.textContent = `COG ${ACV.deg360(s.cog_deg)}°`;
    G.relT.setAttribute("transform", `rotate(${s.wind_rel_deg})`);
    G.relT.style.display = s.wind_speed_mps > 0.05 ? "" : "none";
    G.relA.setAttribute("transform", `rotate(${s.apparent_wind_rel_deg}) scale(0.8)`);
    G.rudAct.setAttribute("transform", `rotate(${-s.rudder_deg * RK} 0 -4)`);
    const sog = s.sog_kn ?? s.speed_kn;
    G.sog.setAttribute("transform", `translate(${sx(sog)},0)`);
    G.sogBar.setAttribute("width", sx(sog) - 8);
    G.air.setAttribute("transform", `translate(${sx(s.air_speed_kn || 0)},0)`);
    const r = rx(s.r_degps);
    G.rot.setAttribute("x", Math.min(0, r)); G.rot.setAttribute("width", Math.abs(r));
    G.rot.setAttribute("fill", s.r_degps >= 0 ? "#3ddc84" : "#f66");
    for (const [g, v] of [[G.pitch[0], s.pitch_port], [G.pitch[1], s.pitch_stbd]]) {
      g.bar.setAttribute("y", Math.min(60, py(v))); g.bar.setAttribute("height", Math.abs(py(v) - 60));
      g.bar.setAttribute("fill", v >= 0 ? "#3ddc84" : "#f66");
    }
    const b = bx(s.bow_thruster);
    G.bow.setAttribute("x", Math.min(0, b)); G.bow.setAttribute("width", Math.abs(b));
    if (!haveCmd) {      // start from the server's command (e.g. after a reconnection)
      cmd.rudder_deg = s.rudder_cmd_deg; cmd.pitch_port = s.pitch_port_cmd;
      cmd.pitch_stbd = s.pitch_stbd_cmd; cmd.bow_thruster = s.bow_thruster_cmd;
      haveCmd = true;
      sentKey = "";
      drawCommand();
    }
    if (document.activeElement !== $("in-rudder")) $("in-rudder").placeholder = f(cmd.rudder_deg, 0);
    if (document.activeElement !== $("in-pitch")) $("in-pitch").placeholder = f(getv("pitch") * 100, 0);
    if (chart) chart.state(s);
  }
  window.ACVTrainee = { last: () => last, predictor: () => lastPred, cmd: () => ({ ...cmd }), session: () => sessionId,
    chart: () => (chart ? chart.info() : null) };

  // -- the view: 3D (own craft or all craft) or the chart -----------------------------------------
  let chart = null;
  const viewerSrc = (follow) => ACV.viewerUrl(viserPort, { follow, view: viewId });
  // The viewer is loaded once; "3D" / "3D all" re-point its camera over REST (PUT /api/views/ID),
  // since reloading it is slow in software rendering (and in headless Chromium with software
  // WebGL a reloaded viser frame is composited washed out, nearly white).
  const viewId = Array.from(crypto.getRandomValues(new Uint8Array(8)), (b) => b.toString(16).padStart(2, "0")).join("");
  let viewerFollow = null;
  async function pointViewer(follow) {
    try {
      await ACV.api(`/api/views/${viewId}`, { method: "PUT", body: { follow } });
      viewerFollow = follow;
      return true;
    } catch (e) { return false; }
  }
  function setView(mode) {
    viewMode = mode;
    for (const [id, m] of [["v-3d", "3d"], ["v-all", "all"], ["v-chart", "chart"]]) $(id).classList.toggle("on", m === mode);
    const is3d = mode !== "chart";
    $("view").hidden = !is3d;
    $("chart").hidden = $("chartbar").hidden = is3d;
    if (is3d && viserPort) {
      const follow = mode === "all" ? "*" : sessionId;
      if (!$("view").getAttribute("src")) { $("view").src = viewerSrc(follow); viewerFollow = follow; }
      else if (follow !== viewerFollow) {
        pointViewer(follow).then((ok) => { if (!ok) { $("view").src = viewerSrc(follow); viewerFollow = follow; } });
      }
    }
    if (!is3d && chart) chart.resize();
    focusControls();
  }
  $("v-3d").addEventListener("click", () => setView("3d"));
  $("v-all").addEventListener("click", () => setView("all"));
  $("v-chart").addEventListener("click", () => setView("chart"));

  function connect() {
    ws = new WebSocket(ACV.wsUrl(`/ws/sessions/${encodeURIComponent(sessionId)}`));
    ws.onopen = () => { ws.send(JSON.stringify({ type: "auth", token: control })); };
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (window.ACVExercise) ACVExercise.onMessage(m, { sessionId, control, token });   // static/exercise.js
      if (m.type === "notice" && (m.kind === "reset" || m.kind === "reposition")) haveCmd = false;  // take the command from the state again
      if (m.type === "state") showState(m);
      else if (m.type === "predictor") { lastPred = m; if (chart) chart.predictor(m); }
      else if (m.type === "hello") { retry = 0; renewals = 0; haveCmd = false; setStatus(m.role === "control" ? "connected" : "watching", true); $("craft").textContent = m.name; message(renewedNote || ""); renewedNote = null; }
      else if (m.type === "error") message(m.detail);
      else if (m.type === "ended") { ended = true; endedDetail = m.detail; message("Session ended: " + m.detail); }
    };
    ws.onclose = async (ev) => {
      setStatus("disconnected", false);
      // The session is gone: deleted by the instructor (ended, then 4410), ended for want of
      // clients (4404), or the control token this tab kept is no longer known (4401). A page
      // opened with the trainee token makes a new session at once (issue 30); at most 3 times in
      // a row without a hello, so that a server that refuses every session cannot loop it.
      const gone = ended || ev.code === 4404 || ev.code === 4410 || (ev.code === 4401 && fromStore);
      if (gone && token && renewals < 3) {
        renewals++;
        const why = ended ? endedDetail || "the session ended" : ev.reason || "the session ended";
        try { await ensureSession(true); renewedNote = `${why}: this is a new session`; start(); }
        catch (e) { setStatus("error", false); message(e.message); }
        return;
      }
      if (gone || ev.code === 4401) {
        message(ev.code === 4401 && !gone ? "not allowed: " + ev.reason : (ended ? "Session ended" : ev.reason || "session ended") +
          (token ? " — reload the page for a new session" : ""));
        if (gone) forget();
        return;
      }
      retry = Math.min(retry + 1, 6);
      setTimeout(connect, 250 * 2 ** retry);   // the session lives on: reconnect and continue
    };
  }

  async function start() {
    try {
      await ensureSession();
      ended = false;
      const tr = $("track");
      tr.href = `/api/sessions/${encodeURIComponent(sessionId)}/track.csv?control=${encodeURIComponent(control)}`;
      tr.download = `track-${sessionId}.csv`;
      tr.hidden = false;
      const cfg = await ACV.api("/api/config");
      viserPort = cfg.viser_port;
      if (window.ACVChart && !chart) {
        chart = ACVChart.create($("chart"), { own: sessionId, token, control, zoomIn: $("c-zoom-in"), zoomOut: $("c-zoom-out"),
          orient: $("c-orient"), range: $("c-range") });
      } else if (chart) chart.setOwn(sessionId);
      if (viserPort) setView(viewMode); else setView("chart");
      connect();
    } catch (e) {
      setStatus("error", false);
      message(e.message);
    }
  }
  buildCompass(); buildWind(); buildRudder(); buildSpeed(); buildRot(); buildPitch(); buildBow();
  focusControls();
  start();
})();
