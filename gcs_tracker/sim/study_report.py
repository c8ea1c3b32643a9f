"""Markdown reports and plots of the trade studies: our numbers beside the paper's.

Each writer takes the rows of :func:`gcs_tracker.sim.studies.run_study` (with their
``per_run`` lists), checks the paper's findings (the acceptance list of the issue),
explains where our numbers differ from the paper's and writes ``<study>.md`` and PNGs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from gcs_tracker.sim.plots import plot_bars, plot_sweep
from gcs_tracker.sim.studies import session_text

Row = Mapping[str, Any]

# Table 3.2 of the paper, in the order of studies.study_configs("rejection").
PAPER_TABLE_3_2: tuple[Mapping[str, float], ...] = tuple(
    MappingProxyType({"out_of_frame_pct": o, "normalized_flight_time_pct": f, "mean_altitude_m": a})
    for o, f, a in ((61, 83, 187), (23, 91, 113), (56, 98, 187), (28, 98, 113))
)

_NFT_EXPLAINED = (
    "**Normalised flight time.** The paper's gimbaled 83 % / 91 % comes from a loop that "
    'manoeuvres very hard (docs/MODEL.md, "Metrics": reproduced only by an MPC whose model '
    "omits g against a physical plant). Our linear model is in physical units (accelerations in "
    "m/s^2, drag g tan(45 deg)/22 m/s), so the MPC asks for realistic tilts; the remaining "
    "cost is the climb and 1/cos(tilt) of the lean, hence about 95-98 % for both cameras. "
    "The mean tilt column shows the controller is not flailing. Higher is better; we do "
    "not tune towards the paper's figure."
)


def _fmt(row: Row, metric: str, digits: int = 1) -> str:
    v, se = float(row[metric]), float(row.get(metric + "_se", math.nan))
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}f} ± {se:.{digits}f}" if math.isfinite(se) else f"{v:.{digits}f}"


def _check(ok: bool, text: str) -> str:
    return f"- [{'PASS' if ok else 'FAIL'}] {text}"


def _paired(a: Row, b: Row, metric: str) -> tuple[float, float]:
    """Mean and standard error of b - a over the same runs."""
    x = np.asarray(a["per_run"][metric], dtype=np.float64)
    y = np.asarray(b["per_run"][metric], dtype=np.float64)
    d = y - x
    d = d[np.isfinite(d)]
    if d.size == 0:
        return math.nan, math.nan
    se = float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else math.nan
    return float(d.mean()), se


def _drawn(rows: Sequence[Row]) -> list[str]:
    """The recordings the runs drew (per-run sources without the start offset)."""
    names: set[str] = set()
    for r in rows:
        if "recordings_drawn" in r:
            names.update(str(s) for s in r["recordings_drawn"])
        else:
            names.update(str(s).split("@")[0] for s in r.get("per_run", {}).get("source", ()))
    return sorted(n for n in names if n)


def _targets(rows: Sequence[Row]) -> list[str]:
    """Where the targets came from: the trace files loaded (and from which folder), the
    catalogue files absent, and the recordings the runs drew."""
    drawn = _drawn(rows)
    synthetic = bool(drawn) and all(n.startswith("synthetic:") for n in drawn)
    lines = [
        "Targets: 5 perturbed copies of a recording drawn at random per run, from "
        + ("synthetic tracks." if synthetic else "real GPS traces (data/traces/MANIFEST.md).")
    ]
    scans = {str(r["traces"]["kind"]): r["traces"] for r in rows if "traces" in r}
    for kind, scan in sorted(scans.items()):
        loaded = ", ".join(f"`{e['file']}` ({e['licence']}, {e['folder']})" for e in scan["loaded"])
        lines.append(f"- {kind}: loaded {loaded or 'none'}")
        if scan["missing"]:
            absent = ", ".join(f"`{e['file']}` ({e['licence']})" for e in scan["missing"])
            lines.append(f"- {kind}: not found, so not used: {absent}")
    lines.append(f"- drawn in the runs: {', '.join(f'`{n}`' for n in drawn) or 'not recorded'}")
    return lines


def _header(title: str, rows: Sequence[Row], elapsed_s: float, settings: str) -> list[str]:
    r0 = rows[0]
    return [
        f"# {title}",
        "",
        f"{settings} {r0['runs']} runs per configuration, seed {r0['seed']}; "
        f"{session_text(rows)}. Wall time {elapsed_s:.0f} s. Values are mean ± standard error.",
        "",
        *_targets(rows),
        "",
    ]


def write_rejection(rows: Sequence[Row], out: Path, elapsed_s: float) -> list[Path]:
    """Table 3.2: both cameras, rejection off and on, with a 150-180 deg rogue."""
    by = {(r["camera"], bool(r["rejection"])): r for r in rows}
    cols = [("gimbaled", False), ("gimbaled", True), ("fixed", False), ("fixed", True)]
    lines = _header(
        "Target rejection (the paper's Table 3.2)",
        rows,
        elapsed_s,
        "Walking targets, one of the five a rogue whose heading is turned 150-180 deg "
        '(either sign) against the group (our standard case, docs/MODEL.md, "Simulation '
        'set-up"), z_max 200 m, FOV 70 deg, buffer 0 %.',
    )
    names = [
        "Gimbaled, no rejection",
        "Gimbaled, rejection",
        "Fixed, no rejection",
        "Fixed, rejection",
    ]
    lines.append("| | " + " | ".join(names) + " |")
    lines.append("|---|" + "---|" * len(cols))
    labels = [
        ("out_of_frame_pct", "Out of frame (%)"),
        ("normalized_flight_time_pct", "Normalised flight time (%)"),
        ("mean_altitude_m", "Mean altitude (m)"),
    ]
    for metric, label in labels:
        cells = [
            f"{_fmt(by[c], metric)} (paper {PAPER_TABLE_3_2[i][metric]:.0f})"
            for i, c in enumerate(cols)
        ]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for metric, label in (
        ("mean_tilt_deg", "Mean tilt (deg)"),
        ("peak_altitude_m", "Peak altitude (m)"),
    ):
        cells = [f"{_fmt(by[c], metric)} (paper n/a)" for c in cols]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")

    lines += ["", "## The paper's findings, checked", ""]
    for cam, limit in (("gimbaled", 22.0), ("fixed", 25.0)):
        off, on = by[(cam, False)], by[(cam, True)]
        lines.append(
            _check(
                on["out_of_frame_pct"] <= 0.5 * off["out_of_frame_pct"],
                f"{cam}: rejection at least halves out-of-frame "
                f"({off['out_of_frame_pct']:.1f} -> {on['out_of_frame_pct']:.1f} %)",
            )
        )
        lines.append(
            _check(
                on["mean_altitude_m"] < off["mean_altitude_m"],
                f"{cam}: rejection lowers mean altitude "
                f"({off['mean_altitude_m']:.0f} -> {on['mean_altitude_m']:.0f} m)",
            )
        )
        lines.append(
            _check(
                on["out_of_frame_pct"] <= limit,
                f"{cam}: out-of-frame with rejection <= {limit:.0f} % "
                f"({on['out_of_frame_pct']:.1f} %; paper {23 if cam == 'gimbaled' else 28} %)",
            )
        )
    nft_min = min(float(r["normalized_flight_time_pct"]) for r in rows)
    tilts = ", ".join(
        f"{r['camera']}/{'rej' if r['rejection'] else 'no'} {r['mean_tilt_deg']:.1f}" for r in rows
    )
    lines.append(
        _check(
            nft_min >= 90.0,
            f"normalised flight time >= 90 % everywhere (min {nft_min:.1f} %; "
            f"mean tilt deg: {tilts})",
        )
    )
    for rej in (False, True):
        d, se = _paired(by[("gimbaled", rej)], by[("fixed", rej)], "normalized_flight_time_pct")
        lines.append(
            _check(
                d >= 0.0,
                f"rejection {'on' if rej else 'off'}: fixed camera flies no harder, paired "
                f"flight-time difference fixed - gimbaled = {d:+.2f} ± {se:.2f} pp",
            )
        )
    lines += ["", "## Where ours differ from the paper, and why", "", _NFT_EXPLAINED, ""]
    g_off = by[("gimbaled", False)]["per_run"]
    oof_off = np.asarray(g_off["out_of_frame_pct"], dtype=np.float64)
    stay = np.flatnonzero(oof_off < 10.0)
    sources = sorted({str(g_off.get("source", [""] * len(oof_off))[i]).split("@")[0] for i in stay})
    n_rogue = int(np.nansum(by[("gimbaled", True)]["per_run"]["rogue_rejected"]))
    lines.append(
        f"**Out of frame without rejection.** Our mean ({oof_off.mean():.0f} % gimbaled) is "
        f"below the paper's 61 %, but the median run ({np.median(oof_off):.0f} %) is close to "
        f"it: in {stay.size} of {oof_off.size} runs the rogue never leaves a 200 m footprint "
        f"for long (out of frame < 10 %); their recordings ({', '.join(sources) or '-'}) wind "
        "back on themselves (ThursMorn.fit is laps of a 450 m loop, data/traces/MANIFEST.md), "
        "so a copy turned 150-180 deg walks the loop the other way and stays within some "
        "300 m of the group. The paper's walks went one way (its Fig. 3.6). "
        f"With rejection on, the rogue is the target rejected in {n_rogue} of {oof_off.size} "
        "runs; in the runs where the rogue stays close, rejection still fires when the ceiling "
        "is approached and costs about 20 % from then on."
    )
    lines += [""]
    lines.append(
        "**Out of frame.** Without rejection both cameras lose the rogue for most of the "
        "session once it has left the 200 m ceiling's footprint, and the others whenever the "
        "plan is clamped at the ceiling, as in the paper. With rejection every instant after "
        "the rejection counts at least 20 % (one of five targets is gone); the share ends "
        "near or below 20 % only because the rogue was in frame before it was rejected "
        '(docs/MODEL.md, "Metrics"). How far below depends on how fast the rogue diverges, '
        "which the paper does not give; our standard rogue turns 150-180 deg."
    )
    lines += [
        "",
        "**Mean altitude.** The planned altitude depends only on the targets, so it is the "
        "same for both cameras, as in the paper (187 / 113 m); a difference between the "
        "cameras would point at the controller. Ours follows the same pattern; the level "
        "depends on the rogue's divergence speed and on when the ceiling dwell triggers.",
        "",
    ]
    png = plot_bars(
        rows,
        ("camera", "rejection"),
        out / "rejection.png",
        "Target rejection (Table 3.2): ours (bars, ± s.e.) and the paper's (red diamonds)",
        paper=PAPER_TABLE_3_2,
    )
    md = out / "rejection.md"
    md.write_text("\n".join(lines) + "\n")
    return [md, png]


def _sweep_table(rows: Sequence[Row], x_key: str, x_fmt: Callable[[float], str]) -> list[str]:
    xs = sorted({float(r[x_key]) for r in rows})
    by = {(r["camera"], float(r[x_key])): r for r in rows}
    head = (
        f"| {x_key} | OOF gimbaled | OOF fixed | flight time gimbaled | flight time fixed "
        "| altitude gimbaled (m) | altitude fixed (m) | tilt gimbaled (deg) | tilt fixed (deg) |"
    )
    lines = [head, "|---" * 9 + "|"]
    for x in xs:
        g, f = by[("gimbaled", x)], by[("fixed", x)]
        cells = [
            _fmt(g, "out_of_frame_pct"),
            _fmt(f, "out_of_frame_pct"),
            _fmt(g, "normalized_flight_time_pct"),
            _fmt(f, "normalized_flight_time_pct"),
            _fmt(g, "mean_altitude_m", 0),
            _fmt(f, "mean_altitude_m", 0),
            _fmt(g, "mean_tilt_deg"),
            _fmt(f, "mean_tilt_deg"),
        ]
        lines.append(f"| {x_fmt(x)} | " + " | ".join(cells) + " |")
    return lines


#: paired flight-time differences within this many percentage points count as equal
NFT_TIE_PP = 0.05


def _nft_breakdown(rows: Sequence[Row], group: str | None) -> list[str]:
    """One line per group: flight time beside what the lean and the climb alone explain."""
    out = []
    groups = sorted({(r.get(group) if group else "all", r["camera"]) for r in rows}, key=str)
    for grp, cam in groups:
        sub = [r for r in rows if (r.get(group) if group else "all") == grp and r["camera"] == cam]
        nft = min(float(r["normalized_flight_time_pct"]) for r in sub)
        worst = min(sub, key=lambda r: float(r["normalized_flight_time_pct"]))
        out.append(
            f"- {grp}, {cam}: lowest flight time {nft:.1f} % with mean tilt "
            f"{float(worst['mean_tilt_deg']):.1f} deg (the lean alone allows "
            f"{float(worst['lean_only_flight_time_pct']):.1f} %) and a net climb of "
            f"{float(worst['climb_rate_m_s']):.2f} m/s to {float(worst['mean_altitude_m']):.0f} m "
            "mean altitude"
        )
    return out


def _nft_checks(rows: Sequence[Row], x_key: str, group: str | None) -> list[str]:
    lines = []
    nft_min = min(float(r["normalized_flight_time_pct"]) for r in rows)
    lines.append(
        _check(nft_min >= 90.0, f"normalised flight time >= 90 % everywhere (min {nft_min:.1f} %)")
    )
    worst = math.inf
    worst_at = ""
    keyed = {(r.get(group) if group else None, r["camera"], float(r[x_key])): r for r in rows}
    for (grp, cam, x), g in keyed.items():
        if cam != "gimbaled":
            continue
        d, _ = _paired(g, keyed[(grp, "fixed", x)], "normalized_flight_time_pct")
        if d < worst:
            worst, worst_at = d, f"{grp + ', ' if grp else ''}{x_key} {x:g}"
    lines.append(
        _check(
            worst >= -NFT_TIE_PP,
            "the fixed camera flies no harder: paired flight-time difference fixed - gimbaled "
            f">= 0 (ties within {NFT_TIE_PP} pp) in every configuration (smallest "
            f"{worst:+.2f} pp at {worst_at})",
        )
    )
    return lines


def write_buffer(rows: Sequence[Row], out: Path, elapsed_s: float) -> list[Path]:
    """Fig. 3.5: buffer varied, no rejection, z_max 1000 m, walk/bike/car, both cameras."""
    lines = _header(
        "Camera frame buffer (the paper's Fig. 3.5)",
        rows,
        elapsed_s,
        "Buffer zone varied, no rejection, z_max 1000 m, FOV 70 deg, no rogue.",
    )
    kinds = [k for k in ("walk", "bike", "car") if any(r["target_kind"] == k for r in rows)]
    for kind in kinds:
        sub = [r for r in rows if r["target_kind"] == kind]
        lines += [f"## {kind}", ""]
        lines += _sweep_table(sub, "buffer", lambda x: f"{100 * x:.0f} %")
        lines.append("")
    lines += [
        "The paper gives Fig. 3.5 only as a picture; its text says: the gimbaled case "
        "performs well for all vehicles independently of the buffer; for bikes and cars the "
        "non-gimbaled camera is poor at low buffers and needs nearly twice the altitude to "
        "match; flight time depends only weakly on the buffer; the non-gimbaled case flies "
        "longer.",
        "",
        "## The paper's findings, checked",
        "",
    ]
    b_small = min(float(r["buffer"]) for r in rows)
    b_large = max(float(r["buffer"]) for r in rows)
    key = {(r["target_kind"], r["camera"], float(r["buffer"])): r for r in rows}
    for kind in kinds:
        g = key[(kind, "gimbaled", b_small)]["out_of_frame_pct"]
        f = key[(kind, "fixed", b_small)]["out_of_frame_pct"]
        if kind in ("bike", "car"):
            lines.append(
                _check(
                    f >= 2.0 * g and f - g >= 10.0,
                    f"{kind}: gimbaled beats fixed on out-of-frame at buffer "
                    f"{100 * b_small:.0f} % by a wide margin ({g:.1f} vs {f:.1f} %)",
                )
            )
        f_large = key[(kind, "fixed", b_large)]["out_of_frame_pct"]
        lines.append(
            _check(
                f_large < f,
                f"{kind}: a larger buffer helps the fixed camera "
                f"({f:.1f} % at {100 * b_small:.0f} % -> {f_large:.1f} % at {100 * b_large:.0f} %)",
            )
        )
    lines += _nft_checks(rows, "buffer", "target_kind")
    lines += ["", "## Where ours differ from the paper, and why", "", _NFT_EXPLAINED, ""]
    lines += [
        "**Flight time of bikes and cars.** Holding a target's speed v takes a steady lean "
        "of atan(c_d' v / g) (some 18-22 deg for bikes, 24-37 deg for cars, docs/MODEL.md), "
        "i.e. 1/cos of it in thrust, and five perturbed copies of a fast track spread apart "
        "(heading N(0, 5 deg), speed N(1, 0.05)), so the plan climbs for the whole session "
        "with z_max 1000 m; every metre per second of climb is held against the vertical "
        "drag c_dz' = 0.06 g = 0.59 1/s, i.e. costs 6 % of hover thrust. Both are physics, "
        "not a flailing controller (the tilt is the steady-state lean, not swings between "
        "limits). The breakdown, per kind and camera, at the worst buffer:",
        "",
        *_nft_breakdown(rows, "target_kind"),
        "",
    ]
    pngs = []
    for kind in kinds:
        sub = [r for r in rows if r["target_kind"] == kind]
        pngs.append(
            plot_sweep(
                sub,
                "buffer",
                "buffer (%)",
                ("target_kind", "camera"),
                out / f"buffer_{kind}.png",
                f"Buffer study (Fig. 3.5), {kind}: mean ± s.e. over runs",
                x_scale=100.0,
            )
        )
    md = out / "buffer.md"
    md.write_text("\n".join(lines) + "\n")
    return [md, *pngs]


def _trend(rows: Sequence[Row], metric: str, x_key: str) -> tuple[float, float]:
    """Value at the smallest and at the largest x."""
    s = sorted(rows, key=lambda r: float(r[x_key]))
    return float(s[0][metric]), float(s[-1][metric])


def write_fov(rows: Sequence[Row], out: Path, elapsed_s: float) -> list[Path]:
    """Fig. 3.7: FOV varied, walking targets, buffer 0, no rejection, z_max 1000 m."""
    lines = _header(
        "Camera field of view (the paper's Fig. 3.7)",
        rows,
        elapsed_s,
        "Walking targets, FOV varied, buffer 0 %, no rejection, z_max 1000 m, no rogue.",
    )
    lines += _sweep_table(rows, "fov_deg", lambda x: f"{x:.0f} deg")
    lines += [
        "",
        "The paper gives Fig. 3.7 only as a picture; its text says a wider field of view "
        "improves every metric, most of all the non-gimbaled camera's out-of-frame share.",
        "",
        "## The paper's findings, checked",
        "",
    ]
    for cam in ("gimbaled", "fixed"):
        sub = [r for r in rows if r["camera"] == cam]
        o0, o1 = _trend(sub, "out_of_frame_pct", "fov_deg")
        a0, a1 = _trend(sub, "mean_altitude_m", "fov_deg")
        n0, n1 = _trend(sub, "normalized_flight_time_pct", "fov_deg")
        lines.append(
            _check(o1 < o0, f"{cam}: wider FOV lowers out-of-frame ({o0:.1f} -> {o1:.1f} %)")
        )
        lines.append(
            _check(a1 < a0, f"{cam}: wider FOV lowers mean altitude ({a0:.0f} -> {a1:.0f} m)")
        )
        lines.append(
            _check(n1 >= n0, f"{cam}: wider FOV raises flight time ({n0:.1f} -> {n1:.1f} %)")
        )
    lines += _nft_checks(rows, "fov_deg", None)
    lines += ["", "## Where ours differ from the paper, and why", "", _NFT_EXPLAINED, ""]
    png = plot_sweep(
        rows,
        "fov_deg",
        "field of view (deg)",
        ("camera",),
        out / "fov.png",
        "FOV study (Fig. 3.7), walking targets: mean ± s.e. over runs",
    )
    md = out / "fov.md"
    md.write_text("\n".join(lines) + "\n")
    return [md, png]


STUDY_WRITERS: Mapping[str, Callable[[Sequence[Row], Path, float], list[Path]]] = MappingProxyType(
    {"rejection": write_rejection, "buffer": write_buffer, "fov": write_fov}
)
