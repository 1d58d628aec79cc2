// ecoheat tablet page: read-only view of /ws/advisory (frame format: docs/wire-format.md).
// The wire is SI (m/s, m, s, C, J); the driver sees mph / ft or km/h / m (toggle, kept in
// localStorage). Conversion happens only here:
"use strict";

const MPS_TO_MPH = 1 / 0.44704; // 1 mph = 0.44704 m/s exactly
const MPS_TO_KMH = 3.6;
const M_TO_FT = 1 / 0.3048; // 1 ft = 0.3048 m exactly
const STALE_MS = 1000; // no frame for this long -> "NO DATA"
const RECONNECT_MIN_MS = 500, RECONNECT_MAX_MS = 5000;
const CHART_PAST_S = 10, CHART_AHEAD_S = 35; // x range of the chart around "now"
const CHART_MIN = { mph: 45, kmh: 70 }; // y axis top at least this (city corridor)

const $ = (id) => document.getElementById(id);
const fmt = (x, nd = 0) => (x == null || !isFinite(x) ? "--" : (Math.abs(x) < 0.5 * 10 ** -nd ? 0 : x).toFixed(nd));

let units = "mph"; // "mph" | "kmh"
try { if (localStorage.getItem("ecoheat-units") === "kmh") units = "kmh"; } catch (e) {}
const UNIT = () => (units === "kmh" ? "km/h" : "mph");
const spd = (v_mps) => (v_mps == null ? null : v_mps * (units === "kmh" ? MPS_TO_KMH : MPS_TO_MPH));
const mph = spd; // the chart's y unit (the chosen one)
// distances: ft / m, rounded to what a driver can use
function dist(m) {
  if (m == null || !isFinite(m)) return "--";
  if (units === "kmh") return (m < 100 ? Math.max(0, Math.round(m)) : Math.round(m / 10) * 10) + " m";
  const ft = m * M_TO_FT;
  return (ft < 100 ? Math.max(0, Math.round(ft / 5) * 5) : Math.round(ft / 10) * 10) + " ft";
}

let ws = null, lastFrameAt = 0, reconnectMs = RECONNECT_MIN_MS, frame = null;
const trail = []; // recent {t_s, v_mps} of the actual speed (grey trace behind the dot)

function connect() {
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws/advisory";
  setConn("connecting…", "bad");
  ws = new WebSocket(url);
  ws.onopen = () => { reconnectMs = RECONNECT_MIN_MS; setConn("connected", "ok");
                      document.body.dataset.connected = "1"; };
  ws.onmessage = (ev) => {
    let f;
    try { f = JSON.parse(ev.data); } catch (e) { return; } // never let a bad frame kill the page
    if (!f || f.type !== "advisory") return;
    onFrame(f);
  };
  ws.onclose = () => {
    document.body.dataset.connected = "0";
    setConn("reconnecting…", "bad");
    setTimeout(connect, reconnectMs);
    reconnectMs = Math.min(reconnectMs * 2, RECONNECT_MAX_MS);
  };
  ws.onerror = () => { try { ws.close(); } catch (e) {} };
}

function setConn(text, cls) { const el = $("conn"); el.textContent = text; el.className = "badge " + cls; }

function onFrame(f) {
  if (frame && f.t_s != null && frame.t_s != null && f.t_s < frame.t_s) trail.length = 0; // new run
  frame = f;
  lastFrameAt = performance.now();
  document.body.dataset.seq = String(f.seq);
  if (f.t_s != null && f.speed_mps != null) {
    trail.push({ t_s: f.t_s, v_mps: f.speed_mps });
    while (trail.length && trail[0].t_s < f.t_s - CHART_PAST_S) trail.shift();
  }
  render();
}

function render() {
  const f = frame;
  if (!f) return;
  for (const el of document.querySelectorAll(".unit")) el.textContent = UNIT();
  $("speed").textContent = fmt(spd(f.speed_mps));
  $("advised").textContent = f.preview_valid ? fmt(spd(f.advised_mps)) : "--";
  const ins = $("instruction"), kind = (f.instruction && f.preview_valid) ? f.instruction.kind : "none";
  ins.textContent = instructionText(f.instruction, f.preview_valid);
  ins.dataset.kind = kind;
  $("invalid").hidden = !!f.valid;
  $("invalid").title = (f.reasons || []).join("; ");
  const car = carDataReasons(f);
  $("cardata").hidden = !car.length;
  $("cardata").textContent = car.length ? "car data missing: " + car[car.length - 1] : "";
  $("mode").textContent = f.mode;
  $("clock").textContent = "t " + fmt(f.t_s, 1) + " s";
  renderSignals(f.signals || []);
  renderHvac(f);
  draw();
}

// the reasons that are about the car's own data (CAN silent or stale, bad frames: the stack's
// vehicle check, ecoheat_core.stack.check_vehicle), said in words on the page: the last one is
// the tick's own (an earlier one may be the last replan's, with an older age)
const CAR_DATA = /^(vehicle state|negative speed)/;
function carDataReasons(f) {
  if (f.valid) return [];
  return (f.reasons || []).filter((r) => typeof r === "string" && CAR_DATA.test(r));
}

// the one instruction: "speed up to 40 mph", "hold 35", "slow to 25 mph", "stop in 750 ft", "wait"
function instructionText(ins, valid) {
  if (!ins || !valid) return "drive normally";
  const v = fmt(spd(ins.target_mps));
  switch (ins.kind) {
    case "stop": return ins.distance_m == null ? "stop" : "stop in " + dist(ins.distance_m);
    case "wait": return "wait";
    case "speed_up": return "speed up to " + v + " " + UNIT();
    case "slow_down": return "slow to " + v + " " + UNIT();
    case "hold": return "hold " + v;
    default: return "drive normally";
  }
}

// countdowns are always true: the lamp's countdown is the signal's own (a red lamp's: the time to
// its green); a phase change that is due shows "…" (never "0 s" or "-0"). The planner's window
// (green_window: when the car can pass, after the queue ahead has cleared) is not the signal's
// green and is labelled "pass": relative to now, no earlier than the current red/yellow ends,
// hidden once it has ended
function countdownText(ttc) {
  if (ttc == null || !isFinite(ttc)) return "--";
  return ttc > 0 ? Math.ceil(ttc) + " s" : "…";
}

const NEXT_PHASE = { red: "green", green: "yellow", yellow: "red" };

function windowText(s, now) {
  const w = s.green_window;
  if (!w || w.start_s == null || w.end_s == null || now == null) return "";
  let a = w.start_s - now;
  const b = Math.floor(w.end_s - now);
  if (s.state !== "green" && s.time_to_change_s != null && s.time_to_change_s > 0)
    a = Math.max(a, s.time_to_change_s);
  if (b <= 0 || Math.ceil(a) >= b) return ""; // ended (or nothing left of it)
  return a <= 0 ? " · pass now–" + b + " s" : " · pass " + Math.ceil(a) + "–" + b + " s";
}

function renderSignals(sigs) {
  const ul = $("siglist");
  ul.replaceChildren();
  if (!sigs.length) {
    const li = document.createElement("li"); li.className = "dim"; li.textContent = "no signal data";
    ul.append(li); return;
  }
  for (const s of sigs) {
    const li = document.createElement("li"); li.className = "sig"; li.dataset.id = s.id;
    const lamp = document.createElement("span"); lamp.className = "lamp " + s.state;
    const cd = document.createElement("span"); cd.className = "countdown";
    cd.textContent = countdownText(s.time_to_change_s);
    cd.title = (NEXT_PHASE[s.state] || "change") + " in " + cd.textContent;
    const info = document.createElement("span"); info.className = "siginfo";
    info.textContent = dist(s.distance_m) + windowText(s, frame.t_s);
    li.append(lamp, cd, info); ul.append(li);
  }
}

function renderHvac(f) {
  const h = f.hvac || {};
  const m = $("hvmode");
  m.textContent = h.valid === false ? "fallback" : (h.mode || "--");
  m.className = "pill " + (h.valid === false ? "fallback" : (h.mode && h.mode.startsWith("eco") ? "eco" : ""));
  $("tsp").textContent = fmt(h.tsp_c, 1) + " °C";
  $("wbl").textContent = fmt(h.w_bl_pct) + " %";
  $("temps").textContent = fmt(f.cabin_c, 1) + " / " + fmt(f.coolant_c, 0) + " °C";
  renderComfort(f.comfort);
  $("engine").textContent = f.engine_on ? "on" : "off";
  const trip = f.trip || {};
  const km = units === "kmh"; // 1 mi = 1609.344 m
  const d = trip.distance_m == null ? null : trip.distance_m / (km ? 1000 : 1609.344);
  $("trip").textContent = trip.e_eq_j == null ? "--" :
    fmt(trip.e_eq_j / 1e6, 2) + " MJ · " + fmt(d, 2) + (km ? " km" : " mi");
}

// ISO 7730 PMV (the server's comfort field): the vote's word and PPD, e.g. "slightly cool -0.8 · 19 %"
function comfortWord(pmv) {
  if (pmv <= -2.5) return "cold";
  if (pmv <= -1.5) return "cool";
  if (pmv <= -0.5) return "slightly cool";
  if (pmv < 0.5) return "neutral";
  if (pmv < 1.5) return "slightly warm";
  if (pmv < 2.5) return "warm";
  return "hot";
}

function renderComfort(c) {
  const el = $("comfort");
  if (!c || c.pmv == null) {
    el.textContent = c && c.status === "loading" ? "…" : "--";
    return;
  }
  const sign = c.pmv > 0 ? "+" : "";
  el.textContent = comfortWord(c.pmv) + " " + sign + fmt(c.pmv, 1) + " · " + fmt(c.ppd, 0) + " %";
}

// ------------------------------------------------------------------ chart
function draw() {
  const c = $("chart"), dpr = window.devicePixelRatio || 1;
  const w = c.clientWidth, h = c.clientHeight;
  if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
  }
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  if (!frame || frame.t_s == null) return;
  const css = getComputedStyle(document.body);
  const col = (n) => css.getPropertyValue(n).trim();
  const pad = { l: 48, r: 12, t: 12, b: 30 };
  const now = frame.t_s;
  const pv = (frame.preview || []).filter((p) => p.t_s != null && p.v_mps != null);
  let top = CHART_MIN[units];
  for (const p of pv) top = Math.max(top, mph(p.v_mps) + 5);
  top = Math.ceil(top / 10) * 10;
  const X = (t) => pad.l + ((t - now + CHART_PAST_S) / (CHART_PAST_S + CHART_AHEAD_S)) * (w - pad.l - pad.r);
  const Y = (v_mph) => h - pad.b - (v_mph / top) * (h - pad.t - pad.b);
  // grid: every 10 mph (km/h) and 10 s
  g.strokeStyle = col("--grid"); g.fillStyle = col("--dim"); g.lineWidth = 1;
  const fpx = Math.round(Math.min(22, Math.max(12, h / 28))); g.font = fpx + "px system-ui";
  for (let v = 0; v <= top; v += 10) {
    g.beginPath(); g.moveTo(pad.l, Y(v)); g.lineTo(w - pad.r, Y(v)); g.stroke();
    g.fillText(String(v), 8, Y(v) + 5);
  }
  for (let s = -CHART_PAST_S; s <= CHART_AHEAD_S; s += 10) {
    g.beginPath(); g.moveTo(X(now + s), pad.t); g.lineTo(X(now + s), h - pad.b); g.stroke();
    g.fillText((s > 0 ? "+" : "") + s + " s", X(now + s) - 12, h - 8);
  }
  g.save(); // keep the traces inside the plot area
  g.beginPath(); g.rect(pad.l, pad.t - 12, w - pad.l - pad.r, h - pad.t - pad.b + 24); g.clip();
  // past speed (grey)
  g.strokeStyle = col("--dim"); g.lineWidth = 3; g.beginPath();
  trail.forEach((p, i) => (i ? g.lineTo : g.moveTo).call(g, X(p.t_s), Y(mph(p.v_mps))));
  g.stroke();
  // planned speed (blue line)
  g.strokeStyle = frame.preview_valid ? col("--blue") : col("--dim"); g.lineWidth = 5;
  g.beginPath();
  pv.forEach((p, i) => (i ? g.lineTo : g.moveTo).call(g, X(p.t_s), Y(mph(p.v_mps))));
  g.stroke();
  // current speed (red dot)
  const dx = X(now), dy = Y(mph(frame.speed_mps ?? 0));
  g.fillStyle = col("--red"); g.beginPath(); g.arc(dx, dy, 11, 0, 2 * Math.PI); g.fill();
  g.restore();
  // test/diagnostic hooks: where the dot and the line are (CSS px)
  c.dataset.dotX = dx.toFixed(1); c.dataset.dotY = dy.toFixed(1);
  c.dataset.linePoints = String(pv.length);
  c.dataset.lineY0 = pv.length ? Y(mph(pv[0].v_mps)).toFixed(1) : "";
  c.dataset.lineYEnd = pv.length ? Y(mph(pv[pv.length - 1].v_mps)).toFixed(1) : "";
  c.dataset.lineAheadS = pv.length ? (pv[pv.length - 1].t_s - now).toFixed(1) : "0";
}

// ------------------------------------------------------------------ stale watch
setInterval(() => {
  const stale = !frame || performance.now() - lastFrameAt > STALE_MS;
  document.body.classList.toggle("stale", stale);
  document.body.dataset.stale = stale ? "1" : "0";
  const el = $("stale");
  el.hidden = !stale;
  if (stale && frame) el.textContent = "NO DATA " + fmt((performance.now() - lastFrameAt) / 1000, 0) + " s";
}, 200);

// night mode: follows prefers-color-scheme until set by hand (then kept in localStorage)
const darkQuery = window.matchMedia ? window.matchMedia("(prefers-color-scheme: dark)") : null;
function setTheme(night) {
  document.body.classList.toggle("night", night);
  document.body.classList.toggle("day", !night);
  $("theme").textContent = night ? "Day" : "Night";
  draw();
}
function savedTheme() { try { return localStorage.getItem("ecoheat-theme"); } catch (e) { return null; } }
$("theme").addEventListener("click", () => {
  const night = !document.body.classList.contains("night");
  try { localStorage.setItem("ecoheat-theme", night ? "night" : "day"); } catch (e) {}
  setTheme(night);
});
setTheme(savedTheme() ? savedTheme() === "night" : !!(darkQuery && darkQuery.matches));
if (darkQuery) darkQuery.addEventListener("change", (e) => { if (!savedTheme()) setTheme(e.matches); });

// mph / km/h
function setUnits(u) {
  units = u;
  try { localStorage.setItem("ecoheat-units", u); } catch (e) {}
  $("units").textContent = u === "kmh" ? "mph" : "km/h"; // the button names the other unit
  document.body.dataset.units = u;
  for (const el of document.querySelectorAll(".unit")) el.textContent = UNIT();
  if (frame) render(); else draw();
}
$("units").addEventListener("click", () => setUnits(units === "kmh" ? "mph" : "kmh"));
setUnits(units);
window.addEventListener("resize", draw);
connect();
