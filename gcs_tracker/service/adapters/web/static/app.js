// The operator's page: one EventSource on /events (the browser reconnects by itself),
// each view document drawn at the next animation frame. window.gcsUi keeps what the
// page did (documents drawn, their latency from production to drawn) for tests and
// for the operator's "page" line.

import { MapView } from "./map.js";
import { History, drawAltitude, drawTilt, drawTimeline } from "./charts.js";

const OLD_AFTER_MS = 1000; // data older than this (since it arrived) is flagged old
const now = () => performance.timeOrigin + performance.now(); // ms since the epoch

const ui = (window.gcsUi = { draws: [], received: 0, errors: 0, lastSeq: null, vehiclePx: null, timeline: [] });
const map = new MapView(document.getElementById("map"));
const hist = new History();
let latest = null;
let latestAt = null;
let framePending = false;

const $ = (id) => document.getElementById(id);
const fmt = (v, unit, digits = 0) => (v === null || v === undefined || !Number.isFinite(v) ? "?" : `${v.toFixed(digits)} ${unit}`);

function badge(el, text, cls) { el.textContent = text; el.className = `badge ${cls || ""}`; }

function drawTable(view) {
  const body = $("targets").tBodies[0];
  const rows = view.status.targets.map((t) => {
    const tr = document.createElement("tr");
    tr.dataset.targetId = t.id; tr.dataset.state = t.state;
    const cells = [t.id, t.state, `${t.age_s.toFixed(1)} s`, t.reason || ""];
    cells.forEach((c, i) => { const td = document.createElement("td"); td.textContent = c; if (i === 3) td.className = "reason"; tr.appendChild(td); });
    return tr;
  });
  body.replaceChildren(...rows);
}

function drawPanels(view) {
  const s = view.status, l = view.link, v = view.vehicle;
  badge($("mode"), `mode ${s.mode ?? "?"}`, s.mode === "OFFBOARD" ? "ok" : "warn");
  badge($("armed"), s.armed ? "armed" : "disarmed", s.armed ? "ok" : "");
  badge($("tracking"), s.tracking ? "tracking" : `not tracking${s.tracking_reason ? `: ${s.tracking_reason}` : ""}`, s.tracking ? "ok" : "warn");
  const exit = $("exit");
  if (view.exit_reason) { badge(exit, `stopped: ${view.exit_reason}`, "bad"); } else exit.className = "badge hidden";
  $("rtt").textContent = fmt(l.rtt_ms, "ms", 1);
  $("telem-age").textContent = fmt(l.telemetry_age_ms, "ms", 0);
  $("sp-rate").textContent = fmt(l.setpoint_rate_hz, "Hz", 1);
  $("battery").textContent = v && Number.isFinite(v.battery_frac) ? `${(100 * v.battery_frac).toFixed(0)} %` : "?";
  $("alts").textContent = `${fmt(v?.alt_m, "m", 1)} / ${fmt(view.planned_alt_m, "m", 1)} (ceiling ${view.limits.z_max_m} m)`;
  $("tilts").textContent = `${fmt(v?.tilt_deg, "deg", 1)} / ${view.limits.tilt_max_deg} deg`;
  const share = s.predicted_in_frame_share;
  $("share").textContent = Number.isFinite(share) ? `${(100 * share).toFixed(0)} %` : "?";
  $("camera").textContent = `${view.limits.camera}, ${view.limits.fov_h_deg} x ${view.limits.fov_v_deg} deg`;
}

function frame() {
  framePending = false;
  const view = latest;
  if (!view) return;
  map.draw(view);
  drawAltitude($("alt-chart"), hist, view);
  drawTilt($("tilt-chart"), hist, view);
  ui.timeline = drawTimeline($("timeline"), hist, view); // the events drawn, as text
  drawTable(view);
  drawPanels(view);
  const drawn = now();
  ui.vehiclePx = map.vehiclePx;
  ui.draws.push({ seq: view.seq, produced_ms: view.produced_unix_s * 1000, received_ms: latestAt, drawn_ms: drawn });
  if (ui.draws.length > 5000) ui.draws.splice(0, 1000);
  const recent = ui.draws.filter((d) => d.drawn_ms > drawn - 2000);
  $("page-rate").textContent = `${(recent.length / 2).toFixed(1)} Hz, ${(drawn - view.produced_unix_s * 1000).toFixed(0)} ms behind`;
}

function onView(event) {
  let view;
  try { view = JSON.parse(event.data); } catch (err) { ui.errors += 1; return; }
  if (view.kind !== "view") return;
  ui.received += 1; ui.lastSeq = view.seq;
  latest = view; latestAt = now();
  hist.add(view);
  if (!framePending) { framePending = true; requestAnimationFrame(frame); }
}

function watchAge() {
  const conn = $("conn");
  const open = source && source.readyState === EventSource.OPEN;
  badge(conn, open ? "connected" : "reconnecting", open ? "ok" : "bad");
  conn.dataset.conn = open ? "open" : "closed";
  const age = $("age");
  if (latestAt === null) { badge(age, "no data yet", "warn"); age.dataset.old = "true"; return; }
  const ms = now() - latestAt;
  const old = ms > OLD_AFTER_MS;
  age.dataset.old = String(old);
  badge(age, old ? `data is ${(ms / 1000).toFixed(1)} s old` : "live", old ? "bad" : "ok");
}

let source = null;
function connect() {
  source = new EventSource("/events");
  source.onmessage = onView;
  source.onerror = () => {
    ui.errors += 1; // a lost connection is retried by the browser itself (retry: 1000) ...
    if (source.readyState === EventSource.CLOSED) setTimeout(connect, 1000); // ... a refused one by us
  };
}
connect();
setInterval(watchAge, 250);
