"""Pictures of one session (the paper's Fig. 3.3/3.4) and of the trade studies (3.5, 3.7).

Plotting lives here and only here: simulation results are plain objects
(:class:`gcs_tracker.sim.closed_loop.SessionRecord`, study rows as dicts) and these
functions draw them with matplotlib's object API (``Figure`` + Agg canvas, no pyplot
global state), writing PNG files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from gcs_tracker.core.camera import footprint_corners

if TYPE_CHECKING:
    from gcs_tracker.sim.closed_loop import SessionRecord

_TARGET_COLOURS = ("tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink")
_ROGUE_COLOUR = "tab:red"


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_session(rec: SessionRecord, path: Path, title: str = "", n_footprints: int = 6) -> Path:
    """Four panels of one run: ground tracks, altitude, attitude, targets out of frame.

    Parameters
    ----------
    rec : SessionRecord
        One run's truth history (targets ``T``, samples ``N``).
    path : Path
        PNG file to write.
    title : str
        Figure title.
    n_footprints : int
        How many true camera footprints to draw along the vehicle path.

    Returns
    -------
    Path
        ``path``.
    """
    fig = Figure(figsize=(12.0, 9.0), layout="constrained")
    axes = fig.subplots(2, 2)
    ax_xy, ax_z = axes[0]
    ax_att, ax_oof = axes[1]
    t = rec.t_s
    n_targets = rec.target_pos_m.shape[1]

    # Ground tracks (Fig. 3.3/3.4 top): targets, vehicle ground path, camera footprints.
    for j in range(n_targets):
        rogue = j in rec.rogue_indices
        colour = _ROGUE_COLOUR if rogue else _TARGET_COLOURS[j % len(_TARGET_COLOURS)]
        label = f"target {j}" + (" (rogue)" if rogue else "")
        ax_xy.plot(rec.target_pos_m[:, j, 0], rec.target_pos_m[:, j, 1], color=colour, lw=1.0)
        ax_xy.plot(*rec.target_pos_m[0, j], "o", color=colour, ms=4, label=label)
    ax_xy.plot(rec.vehicle_pos_m[:, 0], rec.vehicle_pos_m[:, 1], "k-", lw=1.2, label="vehicle")
    for i in np.linspace(0, len(t) - 1, n_footprints).astype(int):
        corners = footprint_corners(
            rec.vehicle_pos_m[i], float(rec.phi_rad[i]), float(rec.theta_rad[i]), rec.camera
        )
        if np.all(np.isfinite(corners)):
            ax_xy.add_patch(Polygon(corners, closed=True, fill=False, ec="0.5", lw=0.8, ls="--"))
    ax_xy.set_xlabel("east (m)")
    ax_xy.set_ylabel("north (m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize=7, loc="best")
    ax_xy.set_title("ground tracks, vehicle path, camera footprints (dashed)")

    ax_z.plot(t, rec.vehicle_pos_m[:, 2], "k-", label="altitude")
    ax_z.plot(t, rec.planned_z_m, "c--", lw=1.0, label="planned altitude z~")
    for t_rej, j in rec.rejections:
        ax_z.axvline(t_rej, color=_ROGUE_COLOUR, lw=0.8, ls=":")
        ax_z.annotate(f"reject {j}", (t_rej, ax_z.get_ylim()[1]), fontsize=7, va="top")
    ax_z.set_xlabel("t (s)")
    ax_z.set_ylabel("altitude (m)")
    ax_z.legend(fontsize=8)

    ax_att.plot(t, np.degrees(rec.phi_rad), label="roll phi")
    ax_att.plot(t, np.degrees(rec.theta_rad), label="pitch theta")
    ax_att.set_xlabel("t (s)")
    ax_att.set_ylabel("attitude (deg)")
    ax_att.legend(fontsize=8)

    oof = (~rec.in_frame).sum(axis=1)
    ax_oof.step(t, oof, where="post", color="tab:red", label="targets out of frame (truth)")
    ax_oof.step(t, rec.rejected.sum(axis=1), where="post", color="0.4", ls="--", label="rejected")
    ax_oof.set_ylim(-0.2, n_targets + 0.2)
    ax_oof.set_xlabel("t (s)")
    ax_oof.set_ylabel("targets")
    ax_oof.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


_METRICS = (
    ("out_of_frame_pct", "out of frame (%)"),
    ("normalized_flight_time_pct", "normalised flight time (%)"),
    ("mean_altitude_m", "mean altitude (m)"),
    ("mean_tilt_deg", "mean tilt (deg)"),
)


def _series(
    rows: Sequence[Mapping[str, Any]], x_key: str, group_keys: Sequence[str]
) -> dict[tuple[Any, ...], list[Mapping[str, Any]]]:
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in group_keys), []).append(row)
    for g in groups.values():
        g.sort(key=lambda r: float(r[x_key]))
    return groups


def plot_sweep(
    rows: Sequence[Mapping[str, Any]],
    x_key: str,
    x_label: str,
    group_keys: Sequence[str],
    path: Path,
    title: str,
    x_scale: float = 1.0,
) -> Path:
    """The metrics against one swept setting, one line per group, with standard errors.

    Parameters
    ----------
    rows : sequence of mapping
        Study rows (keys of :mod:`gcs_tracker.sim.studies`).
    x_key : str
        The swept setting (``"buffer"``, ``"fov_deg"``).
    x_label : str
        Axis label.
    group_keys : sequence of str
        Settings that identify a line (e.g. ``("target_kind", "camera")``).
    path : Path
        PNG file to write.
    title : str
    x_scale : float
        Multiplier for the x values (100 turns a buffer fraction into percent).
    """
    fig = Figure(figsize=(13.0, 3.8), layout="constrained")
    axes = fig.subplots(1, len(_METRICS))
    groups = _series(rows, x_key, group_keys)
    styles = {"gimbaled": "-", "fixed": "--"}
    markers = {"walk": "o", "bike": "s", "car": "^"}
    for key, g in groups.items():
        setting = dict(zip(group_keys, key, strict=True))
        label = ", ".join(str(v) for v in key)
        ls = styles.get(str(setting.get("camera")), "-")
        marker = markers.get(str(setting.get("target_kind")), "o")
        x = np.array([float(r[x_key]) for r in g]) * x_scale
        for ax, (metric, _) in zip(axes, _METRICS, strict=True):
            y = np.array([float(r[metric]) for r in g])
            se = np.array([float(r.get(metric + "_se", math.nan)) for r in g])
            ax.errorbar(x, y, yerr=se, ls=ls, marker=marker, ms=4, capsize=2, label=label)
    for ax, (_, label) in zip(axes, _METRICS, strict=True):
        ax.set_xlabel(x_label)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def _label(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return key if value else f"no {key}"
    return str(value)


def plot_bars(
    rows: Sequence[Mapping[str, Any]],
    label_keys: Sequence[str],
    path: Path,
    title: str,
    paper: Sequence[Mapping[str, float]] | None = None,
) -> Path:
    """Bar chart of the metrics per configuration (Table 3.2), paper values as markers."""
    fig = Figure(figsize=(13.0, 3.8), layout="constrained")
    axes = fig.subplots(1, len(_METRICS))
    labels = ["\n".join(_label(k, r[k]) for k in label_keys) for r in rows]
    x = np.arange(len(rows))
    for ax, (metric, label) in zip(axes, _METRICS, strict=True):
        y = [float(r[metric]) for r in rows]
        se = [float(r.get(metric + "_se", math.nan)) for r in rows]
        ax.bar(x, y, yerr=se, capsize=3, color="tab:blue", alpha=0.8, label="ours")
        if paper is not None:
            py = [p.get(metric, math.nan) for p in paper]
            ax.plot(x, py, "D", color="tab:red", label="paper")
        ax.set_xticks(x, labels, fontsize=6)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)
