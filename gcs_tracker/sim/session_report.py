"""A session report: one self-contained HTML file (plots embedded) of one tracking session.

The report is made from a :class:`SessionData` (plain arrays, in the local plane: metres
east and north of the origin), which ``gcs-tracker report`` reads from a demo's or a live
session's logs (:mod:`gcs_tracker.tools.report`) and ``gcs-tracker simulate`` builds from
its :class:`~gcs_tracker.sim.closed_loop.SessionRecord` (:func:`from_record`). It holds
the metrics; the ground tracks with camera footprints along the vehicle's path; altitude
against the planned altitude and the ceiling; tilt against the lean limit; each target's
state over time with the rejections marked; and the rejections and fix refusals as
tables. Pictures are PNG in ``data:`` URIs and the style is inline: the file needs no
network and no other file.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from gcs_tracker.core.camera import footprint_corners
from gcs_tracker.core.params import CameraParams

if TYPE_CHECKING:
    from gcs_tracker.sim.closed_loop import SessionRecord

FloatArray = npt.NDArray[np.float64]

STATE_COLOURS = {
    "active": "#2e7d32",
    "stale": "#c77700",
    "dropped": "#9e9e9e",
    "rejected": "#b71c1c",
    "conflict": "#8e24aa",
}
DPI = 80


@dataclass
class SessionData:
    """What a report shows; times in seconds of one clock, positions in the local plane.

    Attributes
    ----------
    title : str
    metrics : mapping
        Shown as a table, in order (numbers rounded).
    camera : CameraParams
    z_max_m, tilt_max_deg : float
        The ceiling and the lean limit drawn on the altitude and tilt plots.
    t_s : ndarray (N,)
        The vehicle's sample times.
    vehicle_enu_m : ndarray (N, 3)
        East, north, altitude.
    phi_rad, theta_rad : ndarray (N,)
        The vehicle's attitude in the paper's frame (for the footprints and the tilt).
    targets : mapping id -> ndarray (M, 3)
        Each target's (t_s, east, north) samples.
    planned : ndarray (K, 2) or None
        (t_s, planned altitude).
    states : sequence of (t_s, {id: state})
        The targets' states as the tracker reported them, in time order.
    rejections : sequence of (t_s, id, reason)
    fix_refusals : mapping reason -> count
    notes : sequence of str
        Where the data came from, and what was missing.
    """

    title: str
    metrics: Mapping[str, Any]
    camera: CameraParams
    z_max_m: float
    tilt_max_deg: float
    t_s: FloatArray
    vehicle_enu_m: FloatArray
    phi_rad: FloatArray
    theta_rad: FloatArray
    targets: Mapping[str, FloatArray]
    planned: FloatArray | None = None
    states: Sequence[tuple[float, Mapping[str, str]]] = ()
    rejections: Sequence[tuple[float, str, str]] = ()
    fix_refusals: Mapping[str, int] = field(default_factory=dict)
    notes: Sequence[str] = ()


def _png(fig: Figure) -> str:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def tilt_deg(phi_rad: FloatArray, theta_rad: FloatArray) -> FloatArray:
    """The total tilt of the thrust axis from vertical (deg)."""
    c = np.clip(np.cos(phi_rad) * np.cos(theta_rad), -1.0, 1.0)
    out: FloatArray = np.degrees(np.arccos(c))
    return out


def _ground(data: SessionData, n_footprints: int) -> str:
    fig = Figure(figsize=(8, 7))
    ax = fig.add_subplot()
    for i, (tid, rows) in enumerate(sorted(data.targets.items())):
        colour = f"C{i % 10}"
        ax.plot(rows[:, 1], rows[:, 2], lw=1.2, color=colour, label=f"target {tid}")
        ax.plot(rows[-1, 1], rows[-1, 2], "o", ms=4, color=colour)
    v = data.vehicle_enu_m
    ax.plot(v[:, 0], v[:, 1], "k-", lw=1.6, label="vehicle")
    if len(v):
        ax.plot(v[0, 0], v[0, 1], "k^", ms=7, label="start")
    airborne = np.flatnonzero(v[:, 2] > 2.0)
    for k in (
        airborne[:: max(1, len(airborne) // n_footprints)][:n_footprints] if airborne.size else []
    ):
        quad = footprint_corners(v[k], data.phi_rad[k], data.theta_rad[k], data.camera)
        if np.all(np.isfinite(quad)):
            ax.add_patch(
                Polygon(quad, closed=True, fill=True, alpha=0.12, color="tab:blue", lw=0.8)
            )
            ax.text(v[k, 0], v[k, 1], f"{data.t_s[k] - data.t_s[0]:.0f} s", fontsize=7)
    ax.set(xlabel="east of the origin (m)", ylabel="north of the origin (m)")
    ax.set_title(f"ground tracks and the camera footprint ({data.camera.name} camera)")
    # the tracks set the view: a tilted camera's far corners may lie near the horizon
    pts = np.vstack([v[:, :2], *(rows[:, 1:3] for rows in data.targets.values())])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * max(float(np.max(hi - lo)), 20.0) * 1.25
    ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half))
    ax.set_aspect("equal", adjustable="box")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _png(fig)


def _altitude_tilt(data: SessionData) -> str:
    fig = Figure(figsize=(9, 5.5))
    ax_z, ax_t = fig.subplots(2, 1, sharex=True)
    t = data.t_s - data.t_s[0]
    ax_z.plot(t, data.vehicle_enu_m[:, 2], "k-", lw=1.2, label="altitude")
    if data.planned is not None and len(data.planned):
        ax_z.plot(data.planned[:, 0] - data.t_s[0], data.planned[:, 1], "--", color="tab:orange",
                  label="planned altitude")  # fmt: skip
    ax_z.axhline(data.z_max_m, color="tab:red", ls=":", label=f"ceiling {data.z_max_m:g} m")
    ax_z.set(ylabel="altitude (m)")
    ax_z.legend(fontsize=8, loc="best")
    ax_t.plot(t, tilt_deg(data.phi_rad, data.theta_rad), color="tab:blue", lw=1.0, label="tilt")
    ax_t.axhline(
        data.tilt_max_deg, color="tab:red", ls=":", label=f"lean limit {data.tilt_max_deg:g} deg"
    )
    ax_t.set(xlabel="time (s)", ylabel="tilt (deg)")
    ax_t.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _png(fig)


def _states(data: SessionData) -> str | None:
    ids = sorted({tid for _, st in data.states for tid in st} | {r[1] for r in data.rejections})
    if not ids:
        return None
    fig = Figure(figsize=(9, 0.6 + 0.35 * len(ids)))
    ax = fig.add_subplot()
    t0 = float(data.t_s[0])
    times = [t for t, _ in data.states]
    for row, tid in enumerate(ids):
        for k, (t, st) in enumerate(data.states):
            state = st.get(tid)
            if state is None:
                continue
            t1 = times[k + 1] if k + 1 < len(times) else t
            ax.barh(
                row,
                max(t1 - t, 1e-3),
                left=t - t0,
                color=STATE_COLOURS.get(state, "#555"),
                height=0.6,
            )
    for t, tid, _ in data.rejections:
        if tid in ids:
            ax.plot(t - t0, ids.index(tid), "kx", ms=8, mew=2)
    ax.set_yticks(range(len(ids)), ids)
    ax.set(xlabel="time (s); x marks a rejection")
    handles = [Polygon([[0, 0]], color=c, label=s) for s, c in STATE_COLOURS.items()]
    ax.legend(handles=handles, fontsize=7, ncols=5, loc="upper center", bbox_to_anchor=(0.5, 1.35))
    fig.tight_layout()
    return _png(fig)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return (
            "n/a"
            if not math.isfinite(value)
            else f"{value:.3g}"
            if abs(value) < 1e4
            else f"{value:.0f}"
        )
    if isinstance(value, dict):
        return ", ".join(f"{html.escape(str(k))}: {_fmt(v)}" for k, v in value.items())
    if isinstance(value, list):
        return ", ".join(_fmt(v) for v in value)
    return html.escape(str(value))


def _img(png_b64: str) -> str:
    return f"<img alt='plot' src='data:image/png;base64,{png_b64}'>"


def _table(rows: Sequence[Sequence[Any]], head: Sequence[str]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """body{font:14px/1.4 system-ui,sans-serif;margin:24px auto;max-width:1000px;color:#1d2330}
h1{font-size:22px}h2{font-size:16px;margin-top:28px;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:8px 0}td,th{padding:3px 10px;border-bottom:1px solid #e4e4e4;
text-align:left;vertical-align:top}img{max-width:100%}.note{color:#666;font-size:12px}"""


def render_html(data: SessionData, n_footprints: int = 8) -> str:
    """The report as one HTML document (see the module docstring)."""
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>"
             f"{html.escape(data.title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(data.title)}</h1>"]  # fmt: skip
    parts += [f"<p class='note'>{html.escape(n)}</p>" for n in data.notes]
    parts.append("<h2>metrics</h2>" + _table(list(data.metrics.items()), ["metric", "value"]))
    parts.append("<h2>ground tracks and footprints</h2>" + _img(_ground(data, n_footprints)))
    parts.append("<h2>altitude and tilt</h2>" + _img(_altitude_tilt(data)))
    states = _states(data)
    parts.append("<h2>target states and rejections</h2>")
    if states is not None:
        parts.append(_img(states))
    t0 = float(data.t_s[0])
    rej = [(f"{t - t0:.1f}", tid, reason) for t, tid, reason in data.rejections]
    parts.append(
        _table(rej, ["time (s)", "target", "reason"]) if rej else "<p>no target was rejected</p>"
    )
    if data.fix_refusals:
        parts.append("<h2>fixes refused at the intake</h2>")
        parts.append(_table(sorted(data.fix_refusals.items()), ["reason", "count"]))
    parts.append("</body></html>")
    return "\n".join(parts)


def from_record(rec: SessionRecord, title: str, z_max_m: float, tilt_max_deg: float) -> SessionData:
    """An offline session (``gcs-tracker simulate``) as report data."""
    n_t = rec.target_pos_m.shape[1]
    targets = {
        str(j): np.column_stack([rec.t_s, rec.target_pos_m[:, j, 0], rec.target_pos_m[:, j, 1]])
        for j in range(n_t)
    }
    rejected_at = {str(j): t for t, j in rec.rejections}
    stride = max(1, len(rec.t_s) // 600)
    states = [
        (float(t), {str(j): "rejected" if rec.rejected[k, j] else "active" for j in range(n_t)})
        for k, t in enumerate(rec.t_s)
    ][::stride]
    return SessionData(
        title=title,
        metrics=rec.metrics,
        camera=rec.camera,
        z_max_m=z_max_m,
        tilt_max_deg=tilt_max_deg,
        t_s=rec.t_s,
        vehicle_enu_m=rec.vehicle_pos_m,
        phi_rad=rec.phi_rad,
        theta_rad=rec.theta_rad,
        targets=targets,
        planned=np.column_stack([rec.t_s, rec.planned_z_m]),
        states=states,
        rejections=[
            (rejected_at[str(j)], str(j), r)
            for (_, j), r in zip(rec.rejections, rec.reasons, strict=True)
        ],
        notes=[f"offline session (gcs-tracker simulate); targets from {rec.source}"],
    )
