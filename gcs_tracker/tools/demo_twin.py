"""The offline twin of a live demo session: the same targets, stretch and start state.

A demo (:mod:`gcs_tracker.tools.demo`) replays the scenario ``gcs-tracker simulate``
draws for its seed and ``--duration-s``, but its vehicle takes off at the first fix and is
scored from the moment it is in attitude control (``tau0`` of scenario time, about 13 s:
arming, climb to ``altitude.start_alt_m``), hovering over home, the group's initial
centroid, which the targets have left by then. The offline loop starts at scenario time
0, level above the group. :func:`offline_twins` flies both offline: as ``simulate`` does,
over the demo's scored stretch, and that stretch from the live start state; the last is
the like-for-like comparison of a demo (``scripts/demo_vs_offline.py`` prints all three).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tracker.core.params import TrackerParams
from gcs_tracker.errors import InputError
from gcs_tracker.sim.closed_loop import SessionRecord, SimConfig, simulate
from gcs_tracker.sim.scenarios import Scenario, make_scenarios
from gcs_tracker.tools.score import TRACKING_MODES

TWINS = ("simulate", "stretch", "live_start")  # the sessions offline_twins can fly


@dataclass(frozen=True)
class LiveStart:
    """Where a demo's scored stretch begins: ``tau0_s`` of scenario time, the vehicle at
    ``east_m``, ``north_m`` of home (the group's initial centroid) and ``alt_m`` up."""

    tau0_s: float
    east_m: float
    north_m: float
    alt_m: float


def _rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def live_start(folder: Path) -> LiveStart:
    """The first scored sample of a demo's truth logs (``vehicle.jsonl``, ``targets.jsonl``):
    armed, in attitude control and receiving setpoints, as ``gcs-tracker score`` scores.

    Raises
    ------
    InputError
        If the vehicle never was.
    """
    t0_s = float(_rows(folder / "targets.jsonl")[0]["t_s"])  # scenario time 0
    for row in _rows(folder / "vehicle.jsonl"):
        if row["armed"] and row["mode"] in TRACKING_MODES and row["setpoints_rx"] > 0:
            return LiveStart(float(row["t_unix_s"]) - t0_s, float(row["east_m"]),
                             float(row["north_m"]), float(row["alt_m"]))  # fmt: skip
    raise InputError(f"{folder}: the vehicle never was in attitude control")


def from_tau(sc: Scenario, tau0_s: float) -> Scenario:
    """The scenario from ``tau0_s`` on (to its grid), its time restarting at 0."""
    k = round(tau0_s / float(sc.t_s[1] - sc.t_s[0]))
    return replace(sc, t_s=sc.t_s[k:] - sc.t_s[k], pos_m=sc.pos_m[:, k:],
                   speed_m_s=sc.speed_m_s[:, k:], cog_rad=sc.cog_rad[:, k:])  # fmt: skip


def offline_twins(
    params: TrackerParams, kind: str, seed: int, rogue: bool, duration_s: float,
    start: LiveStart, scored_s: float, source: str = "auto",
    names: tuple[str, ...] = TWINS,
) -> dict[str, SessionRecord]:  # fmt: skip
    """Offline sessions of a demo's scenario (``kind``, ``seed``, ``rogue``, its
    ``--duration-s``), particles seeded as ``simulate`` seeds them; ``names`` picks which
    of the three are flown (each is a whole closed-loop session), by default all:

    - ``"simulate"``: scenario time 0 to ``duration_s``, 20 m above the group;
    - ``"stretch"``: ``scored_s`` from ``start.tau0_s``, 20 m above the group then;
    - ``"live_start"``: that stretch from the vehicle's position and altitude at ``start``.

    Raises
    ------
    InputError
        For a name that is not one of :data:`TWINS`.
    """
    if unknown := sorted(set(names) - set(TWINS)):
        raise InputError(f"unknown offline twin {unknown}: the twins are {', '.join(TWINS)}")
    sc = make_scenarios(kind, 1, seed, rogue=rogue, duration_s=duration_s, source=source,
                        dt_s=params.horizon.dt_s, tail_s=start.tau0_s + scored_s)[0]  # fmt: skip
    stretch = from_tau(sc, start.tau0_s)
    home = sc.pos_m[:, 0].mean(axis=0) + np.array([start.east_m, start.north_m])
    offset = home - stretch.pos_m[:, 0].mean(axis=0)
    sims = {
        "simulate": (sc, SimConfig(params=params, duration_s=duration_s)),
        "stretch": (stretch, SimConfig(params=params, duration_s=scored_s)),
        "live_start": (stretch, SimConfig(params=params, duration_s=scored_s,
                       start_offset_m=(float(offset[0]), float(offset[1])),
                       start_alt_m=start.alt_m)),
    }  # fmt: skip
    particles = np.random.SeedSequence(seed).spawn(2)[1]  # simulate's (its first: targets)
    return {name: simulate(s, cfg, np.random.default_rng(particles))
            for name, (s, cfg) in sims.items() if name in names}  # fmt: skip
