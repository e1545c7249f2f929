// cybercarpet operator console: the page of `cybercarpet run --console` (live) and of
// `cybercarpet view` (replay).  Plain JS, no build step; uPlot (MIT) draws the strip charts.
// A frame is one object with the keys of cybercarpet.console.state.FRAME_FIELDS (SI units).
"use strict";

const MODE = document.body.dataset.mode;          // "live" or "replay"
const TRAIL_S = 5;                                // walker trail on the top view, s
const CHART_S = 30;                               // strip chart window, s
const $ = (id) => document.getElementById(id);

// ------------------------------------------------------------------ the operator key
// Given once as ?token=... (as Jupyter's link); kept for this tab only and taken out of the
// address bar so that it does not end up in a screenshot, the history or a shared link.
const token = (() => {
  const url = new URL(location.href);
  const given = url.searchParams.get("token");
  if (given) {
    sessionStorage.setItem("cybercarpet-token", given);
    url.searchParams.delete("token");
    history.replaceState(null, "", url.pathname + url.search + url.hash);
  }
  return sessionStorage.getItem("cybercarpet-token");
})();

// ------------------------------------------------------------------ state
const cc = {                 // read by the tests (and handy in the browser's console)
  frame: null, frames: [], path: [], lastReply: null, estopClickMs: null, t: 0,
};
window.cc = cc;

function num(x, digits) {
  return (typeof x === "number" && isFinite(x)) ? x.toFixed(digits) : "-";
}
function signed(x, digits) {
  return (typeof x === "number" && isFinite(x)) ? (x >= 0 ? "+" : "") + x.toFixed(digits) : "-";
}

// ------------------------------------------------------------------ strip charts
const CHARTS = [
  {title: "R: walker radius [m]", series: [["R", "R", "#2b6cb0"], ["safe", "safe radius", "#dd6b20"]]},
  {title: "v: belt speed [m/s]", series: [["v_cmd", "commanded", "#2b6cb0"], ["v", "delivered", "#38a169"]]},
  {title: "\u03c9: turntable rate [rad/s]", series: [["omega_cmd", "commanded", "#2b6cb0"], ["omega", "delivered", "#38a169"]]},
  {title: "|a_app|: felt acceleration [m/s\u00b2]", series: [["acc", "|a_app|", "#805ad5"]]},
  {title: "tracker sample age [ms]", series: [["age_ms", "age", "#c53030"]]},
];
const charts = [];

function makeCharts() {
  const box = $("charts");
  const width = Math.max(220, Math.floor((box.clientWidth - 32 - 8 * 4) / 5) - 10);
  for (const spec of CHARTS) {
    const div = document.createElement("div");
    div.className = "chart";
    const title = document.createElement("div");
    title.className = "title";
    title.textContent = spec.title;
    div.appendChild(title);
    box.appendChild(div);
    const opts = {
      width, height: 150, legend: {show: true, live: false}, cursor: {show: false},
      scales: {x: {time: false}},
      axes: [{size: 28}, {size: 44}],
      series: [{label: "t [s]"}].concat(spec.series.map(([, label, color]) => ({
        label, stroke: color, width: 1.5, spanGaps: false,
        dash: label === "safe radius" ? [6, 4] : undefined,
      }))),
    };
    const empty = [[]].concat(spec.series.map(() => []));
    charts.push({spec, plot: new uPlot(opts, empty, div)});
  }
}

function value(f, key) {
  if (key === "safe") return f.limits ? f.limits.safe_radius : null;
  if (key === "age_ms") return (typeof f.age === "number") ? f.age * 1000 : null;
  const x = f[key];
  return (typeof x === "number") ? x : null;
}

function updateCharts(frames) {           // frames: those of the window, in time order
  const t = frames.map((f) => f.t);
  for (const {spec, plot} of charts) {
    const data = [t].concat(spec.series.map(([key]) => frames.map((f) => value(f, key))));
    plot.setData(data);
  }
}

// ------------------------------------------------------------------ top view
function drawTop(f, trail) {
  const cv = $("top");
  const g = cv.getContext("2d");
  const W = cv.width, H = cv.height;
  g.clearRect(0, 0, W, H);
  const radius = (f && f.limits) ? f.limits.radius : 1.5;
  const s = (Math.min(W, H) / 2 - 16) / radius;     // px per m
  const X = (x) => W / 2 + x * s, Y = (y) => H / 2 - y * s;   // X0 right, Y0 up
  // the disc
  g.fillStyle = "#e6ebf1"; g.strokeStyle = "#4a5568"; g.lineWidth = 2;
  g.beginPath(); g.arc(X(0), Y(0), radius * s, 0, 2 * Math.PI); g.fill(); g.stroke();
  if (!f) return;
  const th = (typeof f.theta === "number") ? f.theta : 0;
  const c = Math.cos(th), sn = Math.sin(th);
  // the belt on the turntable: slats across its direction of travel, clipped to the disc
  g.save();
  g.beginPath(); g.arc(X(0), Y(0), radius * s, 0, 2 * Math.PI); g.clip();
  g.strokeStyle = "#cbd5e0"; g.lineWidth = 1;
  for (let d = -radius; d <= radius; d += 0.15) {
    g.beginPath();
    g.moveTo(X(d * c - radius * -sn), Y(d * sn - radius * c));
    g.lineTo(X(d * c + radius * -sn), Y(d * sn + radius * c));
    g.stroke();
  }
  g.restore();
  // turntable angle: a tick on the rim
  g.strokeStyle = "#2d3748"; g.lineWidth = 4;
  g.beginPath(); g.moveTo(X(0.92 * radius * c), Y(0.92 * radius * sn));
  g.lineTo(X(radius * c), Y(radius * sn)); g.stroke();
  // safe radius
  if (f.limits) {
    g.setLineDash([8, 6]); g.strokeStyle = "#dd6b20"; g.lineWidth = 2;
    g.beginPath(); g.arc(X(0), Y(0), f.limits.safe_radius * s, 0, 2 * Math.PI); g.stroke();
    g.setLineDash([]);
  }
  // belt surface velocity: -v (cos theta, sin theta) (paper 1, eq. (1)); arrow from the centre
  const v = (typeof f.v === "number") ? f.v : 0;
  const vmax = (f.limits && f.limits.v_max) || 1;
  const len = 0.15 + 0.6 * Math.min(1, Math.abs(v) / vmax);
  const dir = v >= 0 ? -1 : 1;
  arrow(g, X(0), Y(0), X(dir * len * radius * c), Y(dir * len * radius * sn), "#2f855a", 5);
  g.fillStyle = "#2f855a"; g.font = "13px system-ui, sans-serif";
  g.fillText("belt", X(dir * len * radius * c) + 6, Y(dir * len * radius * sn) - 6);
  // the trail
  if (trail.length > 1) {
    g.strokeStyle = "rgba(229,62,62,0.45)"; g.lineWidth = 2; g.beginPath();
    let started = false;
    for (const p of trail) {
      if (typeof p.x !== "number" || typeof p.y !== "number") { started = false; continue; }
      if (started) g.lineTo(X(p.x), Y(p.y)); else { g.moveTo(X(p.x), Y(p.y)); started = true; }
    }
    g.stroke();
  }
  // the walker: a disc and its heading
  if (typeof f.x === "number" && typeof f.y === "number") {
    const h = (typeof f.heading === "number") ? f.heading : 0;
    const r = Math.max(7, 0.12 * s);
    g.fillStyle = "#e53e3e"; g.strokeStyle = "#742a2a"; g.lineWidth = 2;
    g.beginPath(); g.arc(X(f.x), Y(f.y), r, 0, 2 * Math.PI); g.fill(); g.stroke();
    arrow(g, X(f.x), Y(f.y), X(f.x) + 2.6 * r * Math.cos(h), Y(f.y) - 2.6 * r * Math.sin(h),
          "#742a2a", 3);
    cv.dataset.walkerX = f.x.toFixed(4);
    cv.dataset.walkerY = f.y.toFixed(4);
    cv.dataset.walkerHeading = h.toFixed(4);
    cv.dataset.scalePxM = s.toFixed(3);
  }
  cv.dataset.t = num(f.t, 3);
  // scale bar and axes note
  g.fillStyle = "#4a5568"; g.font = "12px system-ui, sans-serif";
  g.fillText(`radius ${num(radius, 2)} m, safe ${f.limits ? num(f.limits.safe_radius, 2) : "-"} m`, 8, H - 8);
  g.fillText("X0 \u2192, Y0 \u2191", W - 78, H - 8);
}

function arrow(g, x0, y0, x1, y1, color, width) {
  const a = Math.atan2(y1 - y0, x1 - x0), h = 4 + 2.5 * width;
  g.strokeStyle = color; g.fillStyle = color; g.lineWidth = width;
  g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1 - 0.8 * h * Math.cos(a), y1 - 0.8 * h * Math.sin(a));
  g.stroke();
  g.beginPath(); g.moveTo(x1, y1);
  g.lineTo(x1 - h * Math.cos(a - 0.4), y1 - h * Math.sin(a - 0.4));
  g.lineTo(x1 - h * Math.cos(a + 0.4), y1 - h * Math.sin(a + 0.4));
  g.closePath(); g.fill();
}

// ------------------------------------------------------------------ virtual world
function drawWorld(f, path) {
  const cv = $("world");
  const g = cv.getContext("2d");
  const W = cv.width, H = cv.height;
  g.clearRect(0, 0, W, H);
  let x0 = -2, x1 = 2, y0 = -2, y1 = 2;
  const pts = path.filter((p) => typeof p[0] === "number" && typeof p[1] === "number");
  if (f && typeof f.vx === "number") pts.push([f.vx, f.vy]);
  for (const [x, y] of pts) {
    x0 = Math.min(x0, x - 1); x1 = Math.max(x1, x + 1);
    y0 = Math.min(y0, y - 1); y1 = Math.max(y1, y + 1);
  }
  const span = Math.max(x1 - x0, y1 - y0);
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const s = (Math.min(W, H) - 24) / span;
  const X = (x) => W / 2 + (x - cx) * s, Y = (y) => H / 2 - (y - cy) * s;
  // grid: 1, 2, 5, 10 ... m
  const step = [1, 2, 5, 10, 20, 50, 100, 200, 500].find((d) => span / d <= 12) || 1000;
  g.strokeStyle = "#e2e8f0"; g.lineWidth = 1; g.fillStyle = "#a0aec0"; g.font = "11px system-ui";
  for (let gx = Math.ceil((cx - span / 2) / step) * step; gx <= cx + span / 2; gx += step) {
    g.beginPath(); g.moveTo(X(gx), 0); g.lineTo(X(gx), H); g.stroke();
  }
  for (let gy = Math.ceil((cy - span / 2) / step) * step; gy <= cy + span / 2; gy += step) {
    g.beginPath(); g.moveTo(0, Y(gy)); g.lineTo(W, Y(gy)); g.stroke();
  }
  g.fillText(`grid ${step} m`, 8, H - 8);
  if (pts.length > 1) {
    g.strokeStyle = "#2b6cb0"; g.lineWidth = 2.5; g.beginPath();
    g.moveTo(X(pts[0][0]), Y(pts[0][1]));
    for (const [x, y] of pts) g.lineTo(X(x), Y(y));
    g.stroke();
  }
  if (f && typeof f.vx === "number" && typeof f.vy === "number") {
    const h = (typeof f.vheading === "number") ? f.vheading : 0;
    g.fillStyle = "#e53e3e"; g.beginPath(); g.arc(X(f.vx), Y(f.vy), 7, 0, 2 * Math.PI); g.fill();
    arrow(g, X(f.vx), Y(f.vy), X(f.vx) + 28 * Math.cos(h), Y(f.vy) - 28 * Math.sin(h), "#742a2a", 3);
    cv.dataset.walkerX = f.vx.toFixed(4);
    cv.dataset.walkerY = f.vy.toFixed(4);
  }
}

// ------------------------------------------------------------------ status texts
function showStatus(f) {
  if (!f) return;
  const mode = $("mode");
  mode.textContent = f.mode || "?";
  mode.className = "mode mode-" + (f.mode || "unknown");
  $("t").textContent = num(f.t, 2);
  $("rejected").textContent = (f.rejected ?? "-");
  $("overruns").textContent = (f.overruns ?? "-");
  const why = f.fault ? "fault: " + f.fault : (f.stop_reason ? "stop: " + f.stop_reason : "");
  $("reason").textContent = why;
  const L = f.limits;
  if (L) {
    $("limits").textContent =
      `limits: belt |v| \u2264 ${num(L.v_max, 2)} m/s, |a| \u2264 ${num(L.a_max, 2)} m/s\u00b2; ` +
      `turntable |\u03c9| \u2264 ${num(L.omega_max, 2)} rad/s, |\u03b7| \u2264 ${num(L.eta_max, 2)} rad/s\u00b2; ` +
      `platform radius ${num(L.radius, 2)} m, safe radius ${num(L.safe_radius, 2)} m`;
  }
  $("v_cmd").textContent = signed(f.v_cmd, 3);
  $("v").textContent = signed(f.v, 3);
  $("omega_cmd").textContent = signed(f.omega_cmd, 3);
  $("omega").textContent = signed(f.omega, 3);
}

// frames of the last `seconds` before frames[i] (inclusive)
function windowBefore(frames, i, seconds) {
  if (i < 0) return [];
  const t = frames[i].t;
  let j = i;
  while (j > 0 && frames[j - 1].t >= t - seconds) j--;
  return frames.slice(j, i + 1);
}

function render(i) {
  const frames = cc.frames;
  const f = i >= 0 ? frames[i] : null;
  cc.frame = f;
  showStatus(f);
  drawTop(f, windowBefore(frames, i, TRAIL_S));
  drawWorld(f, cc.path);
  updateCharts(windowBefore(frames, i, CHART_S));
}

// ------------------------------------------------------------------ live mode
let ws = null;
function send(cmd) {
  const click_ms = Date.now();            // the click's wall time (the e-stop test uses it)
  if (cmd === "estop") cc.estopClickMs = click_ms;
  const msg = $("message");
  if (!ws || ws.readyState !== WebSocket.OPEN) {
    msg.textContent = `${cmd}: not connected to the console server`;
    msg.className = "message refused";
    return;
  }
  ws.send(JSON.stringify({cmd, token: (cmd === "arm" || cmd === "start") ? token : null, click_ms}));
}

function live() {
  const ks = $("keystate");
  if (token) { ks.textContent = "operator key given: arm and start enabled"; ks.className = "keystate ok"; }
  else { ks.textContent = "no operator key: arm and start will be refused (open the link with ?token=...)"; ks.className = "keystate no"; }
  for (const id of ["arm", "start", "stop", "estop"]) $(id).addEventListener("click", () => send(id));
  document.addEventListener("keydown", (e) => {
    if (e.code === "Space" || e.key === " ") { e.preventDefault(); send("estop"); }
  });
  let dirty = false;
  const connect = () => {
    ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.kind === "hello") {
        cc.frames = m.history || [];
        cc.path = (m.path || []).slice();
        dirty = true;
      } else if (m.kind === "frame") {
        const f = m.frame;
        const last = cc.frames[cc.frames.length - 1];
        if (last && f.t < last.t) { cc.frames = []; cc.path = []; }     // a new run
        cc.frames.push(f);
        while (cc.frames.length > 2 && cc.frames[0].t < f.t - CHART_S - 1) cc.frames.shift();
        const p = cc.path[cc.path.length - 1];
        if (typeof f.vx === "number" && (!p || Math.hypot(f.vx - p[0], f.vy - p[1]) > 0.01)) cc.path.push([f.vx, f.vy]);
        dirty = true;
      } else if (m.kind === "reply") {
        cc.lastReply = m;
        const msg = $("message");
        msg.textContent = m.text;
        msg.className = "message " + (m.ok ? "ok" : "refused");
      }
    };
    ws.onclose = () => {
      $("mode").textContent = "NO LINK"; $("mode").className = "mode mode-unknown";
      setTimeout(connect, 1000);
    };
  };
  connect();
  const tick = () => {
    if (dirty) { dirty = false; render(cc.frames.length - 1); }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}

// ------------------------------------------------------------------ replay mode
async function replay() {
  const r = await fetch("/api/replay");
  const data = await r.json();
  const frames = data.frames;
  cc.frames = frames;
  $("kind").textContent = "replay: " + data.title;
  const t0 = frames.length ? frames[0].t : 0, t1 = frames.length ? frames[frames.length - 1].t : 0;
  const scrub = $("scrub");
  scrub.min = t0; scrub.max = t1; scrub.step = "any";
  $("duration").textContent = num(t1, 2);
  let playing = false, cursor = t0, wall = null;
  const index = (t) => {            // last frame at or before t (binary search)
    let lo = 0, hi = frames.length - 1;
    if (hi < 0 || t < frames[0].t) return hi < 0 ? -1 : 0;
    while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (frames[mid].t <= t) lo = mid; else hi = mid - 1; }
    return lo;
  };
  const show = () => {
    const i = index(cursor);
    cc.t = cursor;
    cc.path = frames.slice(0, i + 1).map((f) => [f.vx, f.vy]);
    render(i);
    scrub.value = cursor;
    $("scrubtime").textContent = num(cursor, 2);
  };
  scrub.addEventListener("input", () => { cursor = parseFloat(scrub.value); show(); });
  const play = $("play");
  const toggle = () => {
    playing = !playing;
    if (playing && cursor >= t1) cursor = t0;
    play.textContent = playing ? "PAUSE" : "PLAY";
    wall = null;
  };
  play.addEventListener("click", toggle);
  document.addEventListener("keydown", (e) => {
    if (e.code === "Space") { e.preventDefault(); toggle(); }
  });
  const tick = (now) => {
    if (playing) {
      if (wall !== null) cursor = Math.min(t1, cursor + (now - wall) / 1000 * parseFloat($("speed").value));
      wall = now;
      if (cursor >= t1) { playing = false; play.textContent = "PLAY"; }
      show();
    }
    requestAnimationFrame(tick);
  };
  show();
  requestAnimationFrame(tick);
}

makeCharts();
render(-1);
if (MODE === "replay") replay(); else live();
