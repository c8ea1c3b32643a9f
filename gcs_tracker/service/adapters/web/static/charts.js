// Time series on canvases: altitude against the planned altitude and the ceiling, tilt
// against the lean limit, and a timeline of rejections and target state changes.

export const WINDOW_S = 120; // seconds of service time shown

export class History {
  constructor() { this.rows = []; this.events = []; this.lastStates = {}; }

  add(view) {
    const t = view.t_s;
    const v = view.vehicle;
    this.rows.push({ t, alt: v ? v.alt_m : null, plan: view.planned_alt_m, tilt: v ? v.tilt_deg : null });
    for (const r of view.rejections) {
      if (!this.events.some((e) => e.kind === "rejected" && e.id === r.id)) this.events.push({ t: r.t_s, id: r.id, kind: "rejected" });
    }
    for (const tg of view.status.targets) {
      if (this.lastStates[tg.id] !== tg.state) {
        if (tg.state !== "rejected") this.events.push({ t, id: tg.id, kind: tg.state });
        this.lastStates[tg.id] = tg.state;
      }
    }
    const t0 = t - WINDOW_S;
    while (this.rows.length && this.rows[0].t < t0) this.rows.shift();
    while (this.events.length > 200) this.events.shift();
  }
}

function axes(ctx, canvas, t1, yMax, label) {
  const w = canvas.width, h = canvas.height;
  const left = 42, right = 8, top = 16, bottom = 18;
  const x = (t) => left + ((t - (t1 - WINDOW_S)) / WINDOW_S) * (w - left - right);
  const y = (v) => top + (1 - v / yMax) * (h - top - bottom);
  ctx.clearRect(0, 0, w, h);
  ctx.strokeStyle = "#ccd"; ctx.lineWidth = 1; ctx.strokeRect(left, top, w - left - right, h - top - bottom);
  ctx.fillStyle = "#555"; ctx.font = "11px sans-serif"; ctx.fillText(label, left, 12);
  for (const frac of [0, 0.5, 1]) ctx.fillText((frac * yMax).toFixed(0), 4, y(frac * yMax) + 4);
  ctx.fillText(`-${WINDOW_S} s`, left, h - 4); ctx.fillText("now", w - right - 22, h - 4);
  return { x, y };
}

function series(ctx, rows, key, x, y, colour, dash = []) {
  ctx.beginPath(); ctx.strokeStyle = colour; ctx.setLineDash(dash); ctx.lineWidth = 1.6;
  let pen = false;
  for (const r of rows) {
    const v = r[key];
    if (v === null || v === undefined || !Number.isFinite(v)) { pen = false; continue; }
    if (pen) ctx.lineTo(x(r.t), y(v)); else ctx.moveTo(x(r.t), y(v));
    pen = true;
  }
  ctx.stroke(); ctx.setLineDash([]);
}

function hline(ctx, canvas, yv, colour, text) {
  ctx.strokeStyle = colour; ctx.setLineDash([6, 4]); ctx.beginPath(); ctx.moveTo(42, yv); ctx.lineTo(canvas.width - 8, yv); ctx.stroke();
  ctx.setLineDash([]); ctx.fillStyle = colour; ctx.fillText(text, canvas.width - 90, yv - 3);
}

export function drawAltitude(canvas, hist, view) {
  const ctx = canvas.getContext("2d");
  const ceiling = view.limits.z_max_m;
  const seen = Math.max(...hist.rows.map((r) => Math.max(r.alt || 0, r.plan || 0)), 10);
  const yMax = Math.min(ceiling * 1.1, Math.max(seen * 1.25, 40));
  const { x, y } = axes(ctx, canvas, view.t_s, yMax, "altitude (m): actual, planned (dashed), ceiling");
  if (ceiling <= yMax) hline(ctx, canvas, y(ceiling), "#b71c1c", `ceiling ${ceiling} m`);
  series(ctx, hist.rows, "alt", x, y, "#111");
  series(ctx, hist.rows, "plan", x, y, "#f08c00", [5, 3]);
}

export function drawTilt(canvas, hist, view) {
  const ctx = canvas.getContext("2d");
  const limit = view.limits.tilt_max_deg;
  const { x, y } = axes(ctx, canvas, view.t_s, limit * 1.15, "tilt (deg) and the lean limit");
  hline(ctx, canvas, y(limit), "#b71c1c", `limit ${limit} deg`);
  series(ctx, hist.rows, "tilt", x, y, "#1f5fbf");
}

const EVENT_COLOUR = { rejected: "#b71c1c", conflict: "#8e24aa", stale: "#c77700", dropped: "#888", active: "#2e7d32" };

export function drawTimeline(canvas, hist, view) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, left = 42, right = 8;
  const t1 = view.t_s;
  const x = (t) => left + ((t - (t1 - WINDOW_S)) / WINDOW_S) * (w - left - right);
  ctx.clearRect(0, 0, w, h);
  ctx.fillStyle = "#555"; ctx.font = "11px sans-serif";
  ctx.fillText("events: rejected (red), conflict, stale, dropped, active", left, 12);
  ctx.strokeStyle = "#ccd"; ctx.strokeRect(left, 18, w - left - right, h - 24);
  let row = 0;
  const shown = [];
  for (const e of hist.events) {
    if (e.t < t1 - WINDOW_S) continue;
    const xe = x(e.t);
    ctx.strokeStyle = EVENT_COLOUR[e.kind] || "#555"; ctx.lineWidth = e.kind === "rejected" ? 3 : 1.5;
    ctx.beginPath(); ctx.moveTo(xe, 20); ctx.lineTo(xe, h - 8); ctx.stroke();
    ctx.fillStyle = ctx.strokeStyle; ctx.fillText(`${e.id} ${e.kind}`, xe + 3, 30 + 11 * (row++ % 5));
    shown.push(`${e.id} ${e.kind}`);
  }
  return shown;
}
