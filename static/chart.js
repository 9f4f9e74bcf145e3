// A chart: a canvas 2D plan of the craft (plain JS, no third-party code), usable by any page.
//   const c = ACVChart.create(canvas, {own: sessionId, token, zoomIn, zoomOut, orient, range});
//   c.state(stateMessage); c.predictor(predictorMessage); c.setOwn(id); c.resize();
// North-up or heading-up, centred on the own craft (or on all craft without one); the own track
// in its own colour, the other craft (GET /api/sessions every 2 s, with a role token) and their
// tracks, range rings, a scale bar, zoom (buttons, + / - keys, the mouse wheel) and the predictor's
// points with the 30 s and 60 s positions. Positions: x north, y east [m] (docs/protocol.md).
// Without an own craft (the instructor page): {fit: true} frames every craft until the user
// zooms; c.sessions(list) feeds the craft from a GET /api/sessions the page makes anyway (then
// no token, no polling of its own); c.highlight(id) draws that craft and its track in the own
// colour, the others as usual.
"use strict";
const ACVChart = (() => {
  const RANGES = [250, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000];   // m, centre to the nearer edge
  const OWN = "#ff4fd8", OTHER = "#ffe14a", PRED = "#3ddc84", TRACK_DT_S = 1.0, TRACK_MAX = 7200;

  function nice(v) {            // 1, 2 or 5 times a power of ten, at most v
    const p = Math.pow(10, Math.floor(Math.log10(v)));
    return [5, 2, 1].map((k) => k * p).find((k) => k <= v) || p;
  }
  function fmtDist(m) { return m >= 1000 ? `${m / 1000} km` : `${m} m`; }

  const instances = [];        // every chart made (static/exercise.js gives them the exercise's scenery)

  function create(canvas, opts = {}) {
    const ctx = canvas.getContext("2d");
    const st = { own: opts.own || null, last: null, pred: null, track: [], tAdd: -1e9, others: new Map(),
      zoom: 3, headingUp: false, dirty: true, hl: null, fit: !!opts.fit, scenery: null };
    const OTHERS_MS = 2000;

    function setOwn(id) { if (id !== st.own) { st.own = id; st.track = []; st.pred = null; st.dirty = true; } }
    function state(s) {
      st.last = s;
      if (s.t_s - st.tAdd >= TRACK_DT_S || s.t_s < st.tAdd) {
        if (s.t_s < st.tAdd) st.track = [];
        st.track.push([s.x_m, s.y_m]);
        if (st.track.length > TRACK_MAX) st.track.splice(0, st.track.length - TRACK_MAX);
        st.tAdd = s.t_s;
      }
      st.dirty = true;
    }
    function predictor(m) { st.pred = m; st.dirty = true; }

    function sessions(list) {          // session records of GET /api/sessions
      const seen = new Set();
      for (const s of list) {
        seen.add(s.id);
        if (s.id === st.own || !s.state) continue;
        const o = st.others.get(s.id) || { name: s.name, track: [], t: -1e9 };
        o.name = s.name; o.x = s.state.x_m; o.y = s.state.y_m; o.h = s.state.heading_deg;
        if (s.state.t_s < o.t) o.track = [];
        if (s.state.t_s !== o.t) o.track.push([o.x, o.y]);
        o.t = s.state.t_s;
        if (o.track.length > TRACK_MAX / 2) o.track.shift();
        st.others.set(s.id, o);
      }
      for (const id of Array.from(st.others.keys())) if (!seen.has(id)) st.others.delete(id);
      st.dirty = true;
    }
    async function pollOthers() {
      try {
        const r = await fetch("/api/sessions", { headers: { Authorization: "Bearer " + opts.token } });
        if (r.ok) sessions(await r.json());
      } catch (e) { /* offline: keep what is drawn */ }
    }
    if (opts.token) {
      setInterval(pollOthers, OTHERS_MS);
      pollOthers();
    }
    function highlight(id) { if (id !== st.hl) { st.hl = id; st.dirty = true; } }

    function resize() {
      const r = canvas.getBoundingClientRect(), d = window.devicePixelRatio || 1;
      if (r.width < 2 || r.height < 2) return;
      canvas.width = Math.round(r.width * d); canvas.height = Math.round(r.height * d);
      st.dirty = true;
    }
    window.addEventListener("resize", resize);
    if (window.ResizeObserver) new ResizeObserver(resize).observe(canvas);    // its box changed (layout, shown)

    function centre() {
      if (st.last) return [st.last.x_m, st.last.y_m];
      const all = Array.from(st.others.values());
      if (!all.length) return [0, 0];
      const xs = all.map((o) => o.x), ys = all.map((o) => o.y);        // the middle of the fleet's extent
      return [(Math.min(...xs) + Math.max(...xs)) / 2, (Math.min(...ys) + Math.max(...ys)) / 2];
    }
    function fitZoom(cx, cy) {         // the smallest range that holds every craft, with a margin
      let far = 0;
      for (const o of st.others.values()) far = Math.max(far, Math.abs(o.x - cx), Math.abs(o.y - cy));
      const k = RANGES.findIndex((r) => r >= 1.15 * far + 100);
      return k < 0 ? RANGES.length - 1 : k;
    }

    function draw() {
      if (!st.dirty || canvas.hidden || canvas.offsetParent === null) return;
      st.dirty = false;
      if (canvas.width < 4) resize();
      const W = canvas.width, H = canvas.height, d = window.devicePixelRatio || 1;
      const [cx, cy] = centre();
      if (st.fit && !st.last) st.zoom = fitZoom(cx, cy);
      const range = RANGES[st.zoom], px = Math.min(W, H) / 2 / range;      // pixels per metre
      const rot = st.headingUp && st.last ? -st.last.heading_deg * Math.PI / 180 : 0;
      // (x north, y east) -> canvas: east to the right, north up, turned by rot about the centre
      const toPx = (x, y) => {
        const e = (y - cy) * px, n = (x - cx) * px;
        return [W / 2 + e * Math.cos(rot) - n * Math.sin(rot), H / 2 - (e * Math.sin(rot) + n * Math.cos(rot))];
      };
      ctx.fillStyle = "#0a2438"; ctx.fillRect(0, 0, W, H);
      ctx.font = `${11 * d}px system-ui, sans-serif`;
      // range rings about the own craft (or the centre)
      const ring = nice(range / 2);
      ctx.strokeStyle = "rgba(140, 190, 220, 0.35)"; ctx.fillStyle = "rgba(170, 210, 235, 0.8)"; ctx.lineWidth = d;
      for (let k = 1; k * ring <= range * 1.5; k++) {
        ctx.beginPath(); ctx.arc(W / 2, H / 2, k * ring * px, 0, 2 * Math.PI); ctx.stroke();
        ctx.fillText(fmtDist(k * ring), W / 2 + 3 * d, H / 2 - k * ring * px - 3 * d);
      }
      // north arrow
      ctx.save(); ctx.translate(W - 26 * d, 44 * d); ctx.rotate(rot);
      ctx.fillStyle = "#f88"; ctx.beginPath(); ctx.moveTo(0, -14 * d); ctx.lineTo(-6 * d, 6 * d); ctx.lineTo(6 * d, 6 * d); ctx.fill();
      ctx.fillText("N", -4 * d, 20 * d); ctx.restore();
      if (st.scenery) drawScenery(ctx, toPx, st.scenery, d, px, rot);
      const line = (pts, colour, width) => {
        if (pts.length < 2) return;
        ctx.strokeStyle = colour; ctx.lineWidth = width * d; ctx.beginPath();
        pts.forEach(([x, y], i) => { const [u, v] = toPx(x, y); if (i) ctx.lineTo(u, v); else ctx.moveTo(u, v); });
        ctx.stroke();
      };
      const craft = (x, y, hdg, colour, label) => {
        const [u, v] = toPx(x, y);
        ctx.save(); ctx.translate(u, v); ctx.rotate(hdg * Math.PI / 180 + rot);
        const L = Math.max(14 * d, 26.8 * px), B = Math.max(8 * d, 14.3 * px);
        ctx.fillStyle = colour; ctx.strokeStyle = "#000"; ctx.lineWidth = d;
        ctx.beginPath(); ctx.moveTo(0, -L / 2); ctx.lineTo(B / 2, L / 3); ctx.lineTo(-B / 2, L / 3); ctx.closePath(); ctx.fill(); ctx.stroke();
        ctx.restore();
        if (label) { ctx.fillStyle = colour; ctx.fillText(label, u + 10 * d, v - 8 * d); }
      };
      for (const [id, o] of st.others) if (id !== st.hl) line(o.track, "rgba(255, 225, 74, 0.6)", 1.5);
      const hl = st.others.get(st.hl);
      if (hl) line(hl.track.concat([[hl.x, hl.y]]), OWN, 2.5);
      line(st.track.concat(st.last ? [[st.last.x_m, st.last.y_m]] : []), OWN, 2.5);
      if (st.pred && st.pred.session_id === st.own) {
        ctx.fillStyle = PRED;
        line(st.pred.points, "rgba(61, 220, 132, 0.5)", 1);
        for (const [x, y] of st.pred.points) { const [u, v] = toPx(x, y); ctx.fillRect(u - 1.5 * d, v - 1.5 * d, 3 * d, 3 * d); }
        for (const [k, a] of [["30 s", st.pred.at_30s], ["60 s", st.pred.at_60s]]) {
          if (!a) continue;
          const [u, v] = toPx(a.x_m, a.y_m);
          ctx.strokeStyle = PRED; ctx.lineWidth = 2 * d; ctx.beginPath(); ctx.arc(u, v, 5 * d, 0, 2 * Math.PI); ctx.stroke();
          ctx.fillText(k, u + 7 * d, v + 4 * d);
        }
      }
      for (const [id, o] of st.others) if (id !== st.hl) craft(o.x, o.y, o.h, OTHER, o.name);
      if (hl) craft(hl.x, hl.y, hl.h, OWN, hl.name);
      if (st.last) {
        const s = st.last, [u, v] = toPx(s.x_m, s.y_m);
        // heading line and the course over ground (a minute's run at the present speed)
        const run = (s.sog_kn || 0) * 0.514444 * 60;
        const end = (deg) => toPx(s.x_m + run * Math.cos(deg * Math.PI / 180), s.y_m + run * Math.sin(deg * Math.PI / 180));
        ctx.lineWidth = 1.5 * d;
        ctx.strokeStyle = "#fff"; ctx.setLineDash([6 * d, 4 * d]); ctx.beginPath(); ctx.moveTo(u, v); ctx.lineTo(...end(s.heading_deg)); ctx.stroke();
        ctx.setLineDash([]);
        ctx.strokeStyle = PRED; ctx.beginPath(); ctx.moveTo(u, v); ctx.lineTo(...end(s.cog_deg ?? s.heading_deg)); ctx.stroke();
        craft(s.x_m, s.y_m, s.heading_deg, OWN, null);
      }
      // scale bar
      const bar = nice(range / 2);
      ctx.fillStyle = "#fff"; ctx.fillRect(12 * d, H - 16 * d, bar * px, 3 * d);
      ctx.fillText(fmtDist(bar), 12 * d, H - 22 * d);
      if (opts.range) opts.range.textContent = `range ${fmtDist(range)}`;
      if (opts.orient) opts.orient.textContent = st.headingUp ? "heading-up" : "north-up";
    }
    setInterval(draw, 100);

    function zoom(k) { st.fit = false; st.zoom = Math.max(0, Math.min(RANGES.length - 1, st.zoom + k)); st.dirty = true; draw(); }
    if (opts.zoomIn) opts.zoomIn.addEventListener("click", () => zoom(-1));
    if (opts.zoomOut) opts.zoomOut.addEventListener("click", () => zoom(1));
    if (opts.orient) opts.orient.addEventListener("click", () => { st.headingUp = !st.headingUp; st.dirty = true; draw(); });
    canvas.addEventListener("wheel", (ev) => { ev.preventDefault(); zoom(ev.deltaY > 0 ? 1 : -1); }, { passive: false });
    window.addEventListener("keydown", (ev) => {
      if (canvas.hidden || ev.target.tagName === "INPUT") return;
      if (ev.key === "+" || ev.key === "=") zoom(-1); else if (ev.key === "-") zoom(1);
    });
    // the exercise's scenery (static/exercise.js): {definition, t_s (exercise time, for the moving ship), current}
    function setScenery(sc) { st.scenery = sc; st.dirty = true; }
    const chart = { state, predictor, setOwn, sessions, highlight, resize, zoom, setScenery, info: () => ({ range: RANGES[st.zoom],
      headingUp: st.headingUp, track: st.track.length, others: st.others.size, pred: st.pred ? st.pred.points.length : 0,
      highlight: st.others.has(st.hl) ? st.hl : null, fit: st.fit, scenery: !!st.scenery }) };
    instances.push(chart);
    return chart;
  }

  // An exercise's scenery on the chart (docs/exercises.md): the lane, the beach, markers, gates (the
  // current one highlighted), the stop box, the landing zone, the ship with its well deck at the
  // exercise time.  Positions [x_m north, y_m east].
  function drawScenery(ctx, toPx, sc, d, px, rot) {
    const def = sc.definition || {}, scn = def.scenery || {};
    const path = (pts, close) => {
      ctx.beginPath();
      pts.forEach(([x, y], i) => { const [u, v] = toPx(x, y); if (i) ctx.lineTo(u, v); else ctx.moveTo(u, v); });
      if (close) ctx.closePath();
    };
    const rect = (cx, cy, hdgDeg, along0, along1, half) => {      // a rectangle along a heading
      const h = hdgDeg * Math.PI / 180, f = [Math.cos(h), Math.sin(h)], s = [-Math.sin(h), Math.cos(h)];
      const p = (a, c) => [cx + a * f[0] + c * s[0], cy + a * f[1] + c * s[1]];
      return [p(along0, -half), p(along1, -half), p(along1, half), p(along0, half)];
    };
    ctx.save();
    ctx.lineWidth = 1.5 * d;
    if (scn.lane) {
      const c = scn.lane.centerline, w = scn.lane.width_m / 2;
      ctx.strokeStyle = "rgba(120, 200, 255, 0.25)"; ctx.lineWidth = Math.max(2 * d, 2 * w * px); path(c); ctx.stroke();
      ctx.lineWidth = d; ctx.setLineDash([8 * d, 6 * d]); ctx.strokeStyle = "rgba(160, 220, 255, 0.7)"; path(c); ctx.stroke();
      ctx.setLineDash([]);
    }
    if (scn.beach) {
      ctx.strokeStyle = "#e8d28a"; ctx.lineWidth = 4 * d; path(scn.beach.line); ctx.stroke();
    }
    ctx.lineWidth = 1.5 * d;
    (def.objectives || []).forEach((o) => {
      const cur = o.id === sc.current, done = (sc.status || {})[o.id];
      const col = done === "passed" ? "#3ddc84" : done === "failed" ? "#ff6b6b" : cur ? "#ffffff" : "#ffb347";
      ctx.strokeStyle = col; ctx.fillStyle = col;
      if (o.type === "gate" || o.type === "beach_landing") {
        ctx.lineWidth = (cur ? 4 : 2.5) * d; path([o.a, o.b]); ctx.stroke();
        for (const p of [o.a, o.b]) { const [u, v] = toPx(...p); ctx.beginPath(); ctx.arc(u, v, 4 * d, 0, 2 * Math.PI); ctx.fill(); }
        const [u, v] = toPx((o.a[0] + o.b[0]) / 2, (o.a[1] + o.b[1]) / 2);
        ctx.fillText(o.label || o.id, u + 8 * d, v - 6 * d);
      } else if (o.type === "stop_in_box") {
        ctx.lineWidth = (cur ? 3 : 2) * d; ctx.setLineDash([5 * d, 4 * d]);
        path(rect(o.center[0], o.center[1], o.heading_deg, -o.length_m / 2, o.length_m / 2, o.width_m / 2), true); ctx.stroke();
        ctx.setLineDash([]);
        const [u, v] = toPx(...o.center); ctx.fillText(o.label || "stop box", u + 8 * d, v);
      }
    });
    for (const m of scn.markers || []) {
      const [u, v] = toPx(...m.at);
      ctx.fillStyle = "#ffd84a"; ctx.beginPath(); ctx.moveTo(u, v - 7 * d); ctx.lineTo(u + 5 * d, v); ctx.lineTo(u, v + 7 * d);
      ctx.lineTo(u - 5 * d, v); ctx.closePath(); ctx.fill(); ctx.fillText(m.name, u + 8 * d, v + 4 * d);
    }
    if (scn.ship) {
      const sh = scn.ship, h = sh.heading_deg * Math.PI / 180, run = sh.speed_kn * 0.514444 * Math.max(0, sc.t_s || 0);
      const cx = sh.start[0] + run * Math.cos(h), cy = sh.start[1] + run * Math.sin(h), L2 = sh.length_m / 2;
      ctx.fillStyle = "#8a96a3"; ctx.strokeStyle = "#20262c"; ctx.lineWidth = d;
      path(rect(cx, cy, sh.heading_deg, -L2, L2 - 0.12 * sh.length_m, sh.beam_m / 2).slice(0, 2).concat(
        [[cx + L2 * Math.cos(h), cy + L2 * Math.sin(h)]], rect(cx, cy, sh.heading_deg, -L2, L2 - 0.12 * sh.length_m, sh.beam_m / 2).slice(2)), true);
      ctx.fill(); ctx.stroke();
      if (sh.well_deck) {
        ctx.fillStyle = "#0a2438";
        path(rect(cx, cy, sh.heading_deg, -L2 - 1, -L2 + sh.well_deck.length_m, sh.well_deck.width_m / 2), true); ctx.fill();
      }
      const [u, v] = toPx(cx, cy); ctx.fillStyle = "#cfd8e0"; ctx.fillText(sh.name || "ship", u + 10 * d, v);
    }
    ctx.restore();
  }
  function setSceneryAll(sc) { for (const c of instances) c.setScenery(sc); }
  return { create, drawScenery, setSceneryAll, instances };
})();
window.ACVChart = ACVChart;
