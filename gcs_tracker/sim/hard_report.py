"""The report of the hard-case study (``hard.md``): fast targets, rogues, two ceilings.

Beyond the paper, whose own conclusion is that the non-gimbaled camera degrades badly
when targets move on the vehicle's time scales. The rows are those of
:func:`gcs_tracker.sim.studies.run_study` for ``"hard"`` (with their ``per_run`` lists);
the report checks the figures the controller is held to and writes ``hard.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gcs_tracker.core.params import TrackerParams
from gcs_tracker.sim.studies import session_text

Row = Mapping[str, Any]

#: the largest out-of-frame share (%) the fixed camera may show, no rogue, z_max 1000 m
FIXED_OUT_MAX_PCT = {"bike": 10.0, "car": 12.0}
#: the same for the gimbaled camera
GIMBALED_OUT_MAX_PCT = 1.0
#: the smallest normalised flight time (%), no rogue, per kind
FLIGHT_TIME_MIN_PCT = {"bike": 90.0, "car": 88.0}
#: the longest time at 40 deg of tilt or more in any run (s)
STEEP_MAX_S = 1.0
#: how far above the ceiling any run may peak (m)
CEILING_MARGIN_M = 0.5

_COLUMNS: tuple[tuple[str, str, Callable[[float], str]], ...] = (
    ("out of frame %", "out_of_frame_pct", lambda v: f"{v:.1f}"),
    ("flight time %", "normalized_flight_time_pct", lambda v: f"{v:.1f}"),
    ("mean alt m", "mean_altitude_m", lambda v: f"{v:.0f}"),
    ("mean tilt deg", "mean_tilt_deg", lambda v: f"{v:.1f}"),
    ("p95 tilt deg", "p95_tilt_deg", lambda v: f"{v:.1f}"),
    ("max s >= 40 deg", "tilt_over_40_s_max", lambda v: f"{v:.1f}"),
    ("max peak alt m", "peak_altitude_m_max", lambda v: f"{v:.1f}"),
)


def _check(ok: bool, text: str) -> str:
    return f"- [{'PASS' if ok else 'FAIL'}] {text}"


def _cell(row: Row, key: str, fmt: Callable[[float], str]) -> str:
    v = float(row[key])
    return fmt(v) if math.isfinite(v) else "n/a"


def hard_checks(rows: Sequence[Row]) -> list[tuple[bool, str]]:
    """Each figure the controller is held to: (passed, what was checked with the number)."""
    out: list[tuple[bool, str]] = []
    for r in rows:
        label = f"{r['target_kind']}, {r['camera']}, {'rogue' if r['rogue'] else 'no rogue'}, "
        label += f"z_max {r['z_max_m']:.0f} m"
        if not r["rogue"] and r["z_max_m"] == 1000.0:
            kind = str(r["target_kind"])
            limit = FIXED_OUT_MAX_PCT[kind] if r["camera"] == "fixed" else GIMBALED_OUT_MAX_PCT
            out.append(
                (
                    r["out_of_frame_pct"] <= limit,
                    f"{label}: out of frame {r['out_of_frame_pct']:.1f} % <= {limit:g} %",
                )
            )
            nft = FLIGHT_TIME_MIN_PCT[kind]
            out.append(
                (
                    r["normalized_flight_time_pct"] >= nft,
                    f"{label}: flight time {r['normalized_flight_time_pct']:.1f} % >= {nft:g} %",
                )
            )
        steep = float(r["tilt_over_40_s_max"])
        out.append((steep <= STEEP_MAX_S, f"{label}: at most {steep:.1f} s >= 40 deg in any run"))
        peak, ceiling = float(r["peak_altitude_m_max"]), float(r["z_max_m"])
        out.append(
            (
                peak <= ceiling + CEILING_MARGIN_M,
                f"{label}: highest peak {peak:.1f} m <= {ceiling + CEILING_MARGIN_M:.1f} m",
            )
        )
    return out


#: the vertical drag of the truth model, in g per m/s of climb (sim_vehicle, Table 3.1)
C_DZ_G = 0.06


def flight_time_lines(rows: Sequence[Row]) -> list[str]:
    """What the flight time of each no-rogue, z_max 1000 m row is made of.

    With linear drag the thrust is about ``(1 + c_dz' climb) / cos(tilt)`` times hover, so
    the flight time is close to the lean-only figure divided by ``1 + c_dz' climb``, the
    net climb rate being fixed by the altitude the group needs at the end.
    """
    lines = [
        "| target | camera | flight time % | lean alone % | net climb m/s | "
        "lean alone / (1 + 0.06 climb) % |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["rogue"] or r["z_max_m"] != 1000.0 or "lean_only_flight_time_pct" not in r:
            continue
        lean, climb = float(r["lean_only_flight_time_pct"]), float(r["climb_rate_m_s"])
        lines.append(
            f"| {r['target_kind']} | {r['camera']} | "
            f"{float(r['normalized_flight_time_pct']):.1f} | {lean:.1f} | {climb:.2f} | "
            f"{lean / (1.0 + C_DZ_G * climb):.1f} |"
        )
    return lines


def write_hard(rows: Sequence[Row], out: Path, elapsed_s: float) -> list[Path]:
    """``hard.md``: the table of every configuration, the flight-time breakdown, the checks."""
    r0 = rows[0]
    tp = TrackerParams()
    mode = tp.mpc_mode
    shaping = [
        name
        for name, on in (
            ("plan jumps blended in", tp.plan_blend),
            ("altitude ramped over the horizon", tp.altitude_ramp),
            ("lean feed-forward and fixed-camera lead", tp.lean_feed_forward),
            ("plan centre on the targets' nominal paths", tp.nominal_centre),
        )
        if on
    ]
    shaped = "; reference shaping: " + ", ".join(shaping) if shaping else ""
    lines = [
        "# Hard cases: fast targets, a rogue, two ceilings (beyond the paper)",
        "",
        f"Bikes and cars, both cameras, with and without the standard 150-180 deg rogue, "
        f"buffer 0 %, FOV 70 deg, rejection on, z_max 200 and 1000 m; MPC mode `{mode}`"
        f"{shaped} (core/reference_shaping.py). "
        f"{r0['runs']} runs per configuration, seed {r0['seed']}; {session_text(rows)}. "
        f"Wall time {elapsed_s:.0f} s. Values are means over the runs, except the two "
        "`max` columns (the largest over the runs).",
        "",
        "The paper's claim (its conclusion): the non-gimbaled camera degrades badly when the "
        "targets move on the vehicle's time scales, because following them takes a steady "
        "lean that points a body-fixed camera away from them. The fixed rows against the "
        "gimbaled ones on the same runs (common random numbers) show how much of that the "
        "controller recovers.",
        "",
        "| target | camera | rogue | z_max m | " + " | ".join(c[0] for c in _COLUMNS) + " |",
        "|---|---|---|---|" + "---|" * len(_COLUMNS),
    ]
    for r in rows:
        cells = [_cell(r, key, fmt) for _, key, fmt in _COLUMNS]
        lines.append(
            f"| {r['target_kind']} | {r['camera']} | {'yes' if r['rogue'] else 'no'} | "
            f"{r['z_max_m']:.0f} | " + " | ".join(cells) + " |"
        )
    lines += [
        "",
        "## What the flight time is made of (no rogue, z_max 1000 m)",
        "",
        "Normalised flight time is hover thrust over mean thrust. With the truth model's "
        f"linear vertical drag ({C_DZ_G:g} g per m/s) climbing costs the same whatever its "
        "profile, so the thrust is close to (1 + 0.06 x net climb rate) / cos(tilt) times "
        "hover: the flight time is about the lean-only figure divided by 1 + 0.06 x the net "
        "climb rate, and the net climb is set by the altitude the spreading group needs "
        "at the end of the session (every particle at t + H in the frame).",
        "",
        *flight_time_lines(rows),
        "",
        "What the best framing rule could do on the buffer study's runs, against an oracle "
        "that knows where the targets truly are: `flight_bound.md` "
        "(`python scripts/flight_time_bound.py --seed 1`).",
    ]
    lines += ["", "## Checks", ""]
    lines += [_check(ok, text) for ok, text in hard_checks(rows)]
    path = out / "hard.md"
    path.write_text("\n".join(lines) + "\n")
    return [path]


__all__ = ["hard_checks", "write_hard"]
