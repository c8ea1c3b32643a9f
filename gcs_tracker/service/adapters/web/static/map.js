// The local-plane map: metres east (x) and north (y) of the origin, drawn on a canvas.
// No tiles, no network: a metre grid, the targets' fixes and predictions, the plan,
// the camera footprint and the vehicle with its track.

const STATE_STYLE = {
  active: { alpha: 1.0, dash: [] },
  stale: { alpha: 0.55, dash: [4, 3] },
  dropped: { alpha: 0.25, dash: [2, 4] },
  rejected: { alpha: 0.9, dash: [] },
  conflict: { alpha: 0.9, dash: [] },
};
const PALETTE = ["#1f77b4", "#2ca02c", "#9467bd", "#17becf", "#8c564b", "#e377c2", "#bcbd22", "#7f7f7f"];

export function colourOf(id) {
  let h = 0;
  for (const ch of id) h = (h * 31 + ch.codePointAt(0)) >>> 0;
  return PALETTE[h % PALETTE.length];
}

// A view (centre and metres per pixel) that grows at once and shrinks slowly, so the
// map does not jump at every snapshot.
export class MapView {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.centre = [0, 0];
    this.mPerPx = 0.5;
    this.vehiclePx = null;
  }

  fit(points) {
    const w = this.canvas.width, h = this.canvas.height;
    if (!points.length) return;
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const [x, y] of points) {
      if (!Number.isFinite(x) || !Number.isFinite(y)) continue;
      x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
    }
    if (!Number.isFinite(x0)) return;
    const span = Math.max((x1 - x0) / (w - 60), (y1 - y0) / (h - 60), 40 / Math.min(w, h));
    this.mPerPx = span > this.mPerPx ? span : this.mPerPx + 0.05 * (span - this.mPerPx);
    const c = [(x0 + x1) / 2, (y0 + y1) / 2];
    this.centre = [this.centre[0] + 0.3 * (c[0] - this.centre[0]), this.centre[1] + 0.3 * (c[1] - this.centre[1])];
  }

  px([e, n]) {
    const w = this.canvas.width, h = this.canvas.height;
    return [w / 2 + (e - this.centre[0]) / this.mPerPx, h / 2 - (n - this.centre[1]) / this.mPerPx];
  }

  grid() {
    const { ctx, canvas } = this;
    const w = canvas.width, h = canvas.height;
    const target = 80 * this.mPerPx;
    const step = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000].find((s) => s >= target) || 5000;
    const [e0, n1] = [this.centre[0] - (w / 2) * this.mPerPx, this.centre[1] + (h / 2) * this.mPerPx];
    const [e1, n0] = [this.centre[0] + (w / 2) * this.mPerPx, this.centre[1] - (h / 2) * this.mPerPx];
    ctx.strokeStyle = "#e2e4ea"; ctx.lineWidth = 1; ctx.fillStyle = "#8a8f9c"; ctx.font = "10px sans-serif";
    ctx.beginPath();
    for (let e = Math.ceil(e0 / step) * step; e <= e1; e += step) {
      const [x] = this.px([e, 0]); ctx.moveTo(x, 0); ctx.lineTo(x, h); ctx.fillText(`${e} m E`, x + 2, h - 4);
    }
    for (let n = Math.ceil(n0 / step) * step; n <= n1; n += step) {
      const [, y] = this.px([0, n]); ctx.moveTo(0, y); ctx.lineTo(w, y); ctx.fillText(`${n} m N`, 2, y - 2);
    }
    ctx.stroke();
    const [ox, oy] = this.px([0, 0]);
    ctx.fillStyle = "#555"; ctx.fillRect(ox - 2, oy - 2, 4, 4); ctx.fillText("origin", ox + 4, oy + 10);
  }

  poly(points, { stroke, fill, width = 1.5, dash = [], close = false }) {
    const ctx = this.ctx;
    const pts = points.filter((p) => p && Number.isFinite(p[0]) && Number.isFinite(p[1]));
    if (pts.length < 2) return;
    ctx.beginPath(); ctx.setLineDash(dash); ctx.lineWidth = width;
    pts.forEach((p, i) => { const [x, y] = this.px(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    if (close) ctx.closePath();
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    if (stroke) { ctx.strokeStyle = stroke; ctx.stroke(); }
    ctx.setLineDash([]);
  }

  draw(view) {
    const { ctx, canvas } = this;
    const states = Object.fromEntries((view.status.targets || []).map((t) => [t.id, t.state]));
    const pts = [];
    for (const t of Object.values(view.targets)) {
      for (const f of t.fixes_m.slice(-5)) pts.push(f);
      if (t.prediction) pts.push(t.prediction.lo_m, t.prediction.hi_m);
    }
    const v = view.vehicle;
    if (v) pts.push([v.e_m, v.n_m]);
    // the footprint's near corners only: a tilted camera's far ones may lie near the horizon
    for (const c of view.footprint_m || []) {
      if (v && Math.hypot(c[0] - v.e_m, c[1] - v.n_m) <= 1.5 * Math.max(v.alt_m, 10)) pts.push(c);
    }
    this.fit(pts);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    this.grid();
    if (view.footprint_m && view.footprint_m.length === 4) {
      this.poly(view.footprint_m, { stroke: "rgba(30,110,220,.8)", fill: "rgba(30,110,220,.15)", close: true });
    }
    if (view.plan_m) this.poly(view.plan_m, { stroke: "#f08c00", width: 2.5 });
    for (const [id, t] of Object.entries(view.targets)) this.target(id, t, states[id] || "active");
    this.poly(view.track_m || [], { stroke: "#333", width: 1 });
    this.vehiclePx = null;
    if (view.vehicle && Number.isFinite(view.vehicle.e_m)) {
      const [x, y] = this.px([view.vehicle.e_m, view.vehicle.n_m]);
      ctx.fillStyle = "#111"; ctx.beginPath(); ctx.moveTo(x, y - 9); ctx.lineTo(x + 7, y + 6); ctx.lineTo(x - 7, y + 6);
      ctx.closePath(); ctx.fill();
      ctx.fillText(`${view.vehicle.alt_m?.toFixed(0)} m`, x + 9, y + 4);
      this.vehiclePx = [x, y];
    }
    ctx.fillStyle = "#555"; ctx.fillText(`${(80 * this.mPerPx).toFixed(0)} m per 80 px`, canvas.width - 110, 14);
  }

  target(id, t, state) {
    const ctx = this.ctx;
    const colour = colourOf(id);
    const style = STATE_STYLE[state] || STATE_STYLE.active;
    ctx.globalAlpha = style.alpha;
    this.poly(t.fixes_m, { stroke: colour, width: 1.2, dash: style.dash });
    for (const f of t.fixes_m) {
      const [x, y] = this.px(f); ctx.fillStyle = colour; ctx.fillRect(x - 1.5, y - 1.5, 3, 3);
    }
    const last = t.fixes_m[t.fixes_m.length - 1];
    if (t.prediction) {
      const { lo_m: lo, hi_m: hi, mean_m: mean } = t.prediction;
      this.poly([lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]], { stroke: colour, dash: [3, 3], width: 1, close: true });
      if (last) this.poly([last, mean], { stroke: colour, dash: [1, 3], width: 1 });
      const [mx, my] = this.px(mean); ctx.strokeStyle = colour; ctx.beginPath(); ctx.arc(mx, my, 3.5, 0, 2 * Math.PI); ctx.stroke();
    }
    if (last) {
      const [x, y] = this.px(last);
      ctx.fillStyle = colour; ctx.beginPath(); ctx.arc(x, y, 5, 0, 2 * Math.PI); ctx.fill();
      if (state === "rejected" || state === "conflict") {
        ctx.strokeStyle = state === "rejected" ? "#b71c1c" : "#8e24aa"; ctx.lineWidth = 2.5;
        ctx.beginPath(); ctx.moveTo(x - 7, y - 7); ctx.lineTo(x + 7, y + 7); ctx.moveTo(x + 7, y - 7); ctx.lineTo(x - 7, y + 7); ctx.stroke();
      }
      ctx.fillStyle = "#222"; ctx.font = "11px sans-serif";
      ctx.fillText(state === "active" ? id : `${id} (${state})`, x + 7, y - 6);
    }
    ctx.globalAlpha = 1.0;
  }
}
