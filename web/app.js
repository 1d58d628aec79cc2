// ecoheat tablet page: read-only view of /ws/advisory (frame format: docs/wire-format.md).
// The wire is SI (m/s, m, s, C, J); the driver sees mph. Conversion happens only here:
"use strict";

const MPS_TO_MPH = 1 / 0.44704; // 1 mph = 0.44704 m/s exactly
const STALE_MS = 1000; // no frame for this long -> "NO DATA"
const RECONNECT_MIN_MS = 500, RECONNECT_MAX_MS = 5000;
const CHART_PAST_S = 10, CHART_AHEAD_S = 35; // x range of the chart around "now"
const CHART_MIN_MPH = 45; // y axis top at least this (city corridor)

const $ = (id) => document.getElementById(id);
const mph = (v_mps) => (v_mps == null ? null : v_mps * MPS_TO_MPH);
const fmt = (x, nd = 0) => (x == null || !isFinite(x) ? "--" : x.toFixed(nd));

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
  $("speed").textContent = fmt(mph(f.speed_mps));
  $("advised").textContent = f.preview_valid ? fmt(mph(f.advised_mps)) : "--";
  $("strategy").textContent = f.preview_valid ? strategyText(f.strategy) : "advice unavailable";
  $("invalid").hidden = !!f.valid;
  $("invalid").title = (f.reasons || []).join("; ");
  $("mode").textContent = f.mode;
  $("clock").textContent = "t " + fmt(f.t_s, 1) + " s";
  renderSignals(f.signals || []);
  renderHvac(f);
  draw();
}

function strategyText(s) {
  return { cruise: "cruise", speed_up: "speed up", slow_down: "slow down", stop: "prepare to stop",
           none: "" }[s] ?? s;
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
    cd.textContent = s.time_to_change_s == null ? "--" : Math.max(0, Math.ceil(s.time_to_change_s)) + " s";
    const info = document.createElement("span");
    const dist_ft = s.distance_m == null ? null : s.distance_m / 0.3048; // 1 ft = 0.3048 m
    let text = fmt(dist_ft) + " ft";
    if (s.green_window) text += " · green " + fmt(s.green_window.start_s - frame.t_s) + "–" +
                                 fmt(s.green_window.end_s - frame.t_s) + " s";
    info.textContent = text;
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
  $("engine").textContent = f.engine_on ? "on" : "off";
  const trip = f.trip || {};
  const miles = trip.distance_m == null ? null : trip.distance_m / 1609.344; // 1 mi = 1609.344 m
  $("trip").textContent = trip.e_eq_j == null ? "--" :
    fmt(trip.e_eq_j / 1e6, 2) + " MJ · " + fmt(miles, 2) + " mi";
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
  let top = CHART_MIN_MPH;
  for (const p of pv) top = Math.max(top, mph(p.v_mps) + 5);
  top = Math.ceil(top / 10) * 10;
  const X = (t) => pad.l + ((t - now + CHART_PAST_S) / (CHART_PAST_S + CHART_AHEAD_S)) * (w - pad.l - pad.r);
  const Y = (v_mph) => h - pad.b - (v_mph / top) * (h - pad.t - pad.b);
  // grid: every 10 mph and 10 s
  g.strokeStyle = col("--grid"); g.fillStyle = col("--dim"); g.lineWidth = 1; g.font = "14px system-ui";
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

$("theme").addEventListener("click", () => {
  const night = document.body.classList.toggle("night");
  document.body.classList.toggle("day", !night);
  $("theme").textContent = night ? "Day" : "Night";
  try { localStorage.setItem("ecoheat-theme", night ? "night" : "day"); } catch (e) {}
  draw();
});
try { if (localStorage.getItem("ecoheat-theme") === "night") $("theme").click(); } catch (e) {}
window.addEventListener("resize", draw);
connect();
