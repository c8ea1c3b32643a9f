"""The ``ui-snapshot`` task: what the operator's page draws, as one JSON document.

At ``ViewConfig.rate_hz`` (wall clock: the page is for a person, whatever ``--speed``)
the task reads the shared state, builds the *view document* and hands its JSON bytes to
a :class:`ports.ViewSink` (``adapters.web``), which never waits: the page reads the
latest snapshot, the control loop is never awaited on its behalf. The document holds

* ``status``: the status document of ``gcs-tracker/status`` (``app/status.py``);
* ``vehicle``: its position in the local plane (metres east and north of the origin),
  altitude, attitude, tilt, battery; ``track_m``: its recent ground track;
* ``footprint_m``: the camera's ground quadrilateral (``core.camera.footprint_corners``:
  tilted with the vehicle for the fixed camera, a nadir rectangle for the gimbaled one);
* ``plan_m``: the planned frame centres over the horizon, ``planned_alt_m``;
* ``targets``: each target's recent fixes and its prediction at ``t + H`` (particle
  mean and box, from the tracker's last step);
* ``rejections``: every rejection of the session (id, time, reason);
* ``limits``: ceiling, floor, lean limit, the camera; ``link``: round trip, telemetry
  age, setpoint rate; ``exit_reason`` once the service is stopping;
* ``seq`` and ``produced_unix_s`` (``time.time()`` when built): the page says when its
  data is old and measures its latency against it.

The fixes are recorded by a fix observer (``ServiceState.fix_observers``), bounded per
target; targets the status has forgotten are forgotten here too.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs_tracker.core.camera import footprint_corners
from gcs_tracker.core.geodesy import geodetic_to_enu
from gcs_tracker.core.params import CameraParams
from gcs_tracker.errors import InputError
from gcs_tracker.service.app.control import observation
from gcs_tracker.service.app.fix_intake import FixIntake
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.app.status import finite_or_none, status_document
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.ports import ViewSink

log = logging.getLogger(__name__)

VIEW_VERSION = 1


@dataclass(frozen=True)
class ViewConfig:
    """What the view shows and how often (``rate_hz`` in wall seconds)."""

    camera: CameraParams = field(default_factory=CameraParams)
    z_min_m: float = 10.0
    z_max_m: float = 200.0
    tilt_max_rad: float = math.radians(45.0)
    horizon_s: float = 5.0
    rate_hz: float = 10.0
    track_points: int = 300  # the vehicle's track: the newest this many snapshots
    fixes_per_target: int = 30

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 60.0):
            raise ValueError(f"view rate_hz must be in [1, 60], got {self.rate_hz!r}")
        if self.track_points < 2 or self.fixes_per_target < 1:
            raise ValueError("view track_points must be >= 2 and fixes_per_target >= 1")


def _r(value: float, digits: int = 2) -> float | None:
    v = finite_or_none(value)
    return None if v is None else round(v, digits)


def _pair(p: Any, digits: int = 2) -> list[float | None]:
    return [_r(float(p[0]), digits), _r(float(p[1]), digits)]


class ViewRecorder:
    """Builds view documents from the shared state; keeps the fixes and the track."""

    def __init__(self, state: ServiceState, intake: FixIntake, config: ViewConfig) -> None:
        self.state = state
        self.intake = intake
        self.config = config
        self.seq = 0
        self.fixes: dict[str, deque[tuple[float, float, float]]] = {}
        self.track: deque[tuple[float, float]] = deque(maxlen=config.track_points)
        self._rate_mark: tuple[float, int] | None = None  # (service clock, setpoints_sent)
        self.setpoint_rate_hz: float | None = None
        self.publish_wall_s: deque[float] = deque(maxlen=10_000)  # build + offer, per document
        self.errors = 0  # documents that could not be built (logged; the service flies on)
        state.fix_observers.append(self.on_fix)

    def on_fix(self, fix: TargetFix) -> None:
        """An admitted fix: kept (east, north, GPS time) among its target's newest."""
        origin = self.state.origin
        if origin is None:
            return
        east, north, _ = geodetic_to_enu(origin, fix.lat_deg, fix.lon_deg)
        ring = self.fixes.get(fix.target_id)
        if ring is None:
            ring = self.fixes[fix.target_id] = deque(maxlen=self.config.fixes_per_target)
        ring.append((float(east), float(north), fix.t_s))

    def _setpoint_rate(self, now_t: float) -> float | None:
        """Setpoints sent per second of the service's clock, over the last second or so."""
        sent = self.state.counters.setpoints_sent
        if self._rate_mark is None:
            self._rate_mark = (now_t, sent)
        elif now_t - self._rate_mark[0] >= 1.0:
            t0, n0 = self._rate_mark
            self.setpoint_rate_hz = round((sent - n0) / (now_t - t0), 1)
            self._rate_mark = (now_t, sent)
        return self.setpoint_rate_hz

    def _vehicle(self, now_s: float) -> tuple[dict[str, Any] | None, list[list[float | None]]]:
        """The vehicle (local plane) and the camera footprint, or (None, [])."""
        st = self.state
        telem = st.telemetry
        if telem is None or st.origin is None:
            return None, []
        try:
            obs = observation(st, telem, now_s)
        except InputError:
            return None, []
        east, north, alt = (float(v) for v in obs.pos_m)
        tilt = math.acos(max(-1.0, min(1.0, math.cos(telem.roll_rad) * math.cos(telem.pitch_rad))))
        self.track.append((round(east, 1), round(north, 1)))
        corners = footprint_corners(obs.pos_m, obs.phi_rad, obs.theta_rad, self.config.camera)
        vehicle = {
            "e_m": _r(east),
            "n_m": _r(north),
            "alt_m": _r(alt),
            "roll_deg": _r(math.degrees(telem.roll_rad)),
            "pitch_deg": _r(math.degrees(telem.pitch_rad)),
            "tilt_deg": _r(math.degrees(tilt)),
            "battery_frac": _r(telem.battery_remaining_frac, 3),
        }
        return vehicle, [_pair(c, 1) for c in corners]

    def _targets(self, known: set[str]) -> dict[str, Any]:
        """Each known target's fixes and prediction at ``t + H``; others forgotten."""
        for tid in [t for t in self.fixes if t not in known]:
            del self.fixes[tid]
        out = self.state.last_output
        preds = {} if out is None else {p.target_id: p for p in out.predictions}
        targets: dict[str, Any] = {}
        for tid in sorted(known):
            p = preds.get(tid)
            targets[tid] = {
                "fixes_m": [[round(e, 1), round(n, 1), t] for e, n, t in self.fixes.get(tid, ())],
                "prediction": None
                if p is None
                else {"mean_m": _pair(p.mean_m), "lo_m": _pair(p.lo_m), "hi_m": _pair(p.hi_m)},
            }
        return targets

    def document(self, now_s: float) -> dict[str, Any]:
        """The view document now (JSON-ready; see the module docstring)."""
        st, cfg = self.state, self.config
        status = status_document(st, self.intake, now_s)
        vehicle, footprint = self._vehicle(now_s)
        out = st.last_output
        plan = None if out is None or out.plan is None else np.asarray(out.plan.xy_m)
        if plan is not None:  # about 25 of its centres, the last (t + H) among them
            plan = plan[np.unique(np.r_[0 : len(plan) : max(1, len(plan) // 25), len(plan) - 1])]
        cam = cfg.camera
        self.seq += 1
        return {
            "kind": "view",
            "version": VIEW_VERSION,
            "seq": self.seq,
            "produced_unix_s": time.time(),
            "t_s": now_s,
            "status": status,
            "vehicle": vehicle,
            "track_m": [list(p) for p in self.track],
            "footprint_m": footprint,
            "plan_m": None if plan is None else [_pair(p, 1) for p in plan],
            "planned_alt_m": status["desired_alt_m"],
            "targets": self._targets({t["id"] for t in status["targets"]}),
            "rejections": []
            if out is None
            else [{"id": r.target_id, "t_s": r.t_s, "reason": r.reason} for r in out.rejected],
            "limits": {
                "z_min_m": cfg.z_min_m,
                "z_max_m": cfg.z_max_m,
                "tilt_max_deg": round(math.degrees(cfg.tilt_max_rad), 2),
                "camera": cam.name,
                "fov_h_deg": round(math.degrees(cam.fov_h_rad), 2),
                "fov_v_deg": round(math.degrees(cam.fov_v_rad), 2),
                "horizon_s": cfg.horizon_s,
            },
            "link": {**status["link"], "setpoint_rate_hz": self._setpoint_rate(now_s)},
            "exit_reason": None if st.exit_reason is None else st.exit_reason.name,
        }

    def encode(self, now_s: float) -> bytes:
        """The view document as compact JSON bytes (NaN-free)."""
        return json.dumps(self.document(now_s), separators=(",", ":"), allow_nan=False).encode()


async def run_view(recorder: ViewRecorder, sink: ViewSink, now_s: Callable[[], float]) -> None:
    """Offer a view document to ``sink`` every ``1 / rate_hz`` wall seconds, forever.

    ``now_s`` is the service clock's (scaled Unix seconds). A stop request is shown at
    once (the document then carries the exit reason). Building the document takes
    about a millisecond; the sink never waits.
    """
    stop = recorder.state.stop_requested
    period_s = 1.0 / recorder.config.rate_hz
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    stopping = False
    while True:
        t0 = time.perf_counter()
        try:
            sink.offer(recorder.encode(now_s()))
        except Exception as exc:  # a bug of the page's must never stop the flight
            recorder.errors += 1
            if recorder.errors == 1 or recorder.errors % 100 == 0:
                log.error("view document %d not built: %r", recorder.errors, exc)
        recorder.publish_wall_s.append(time.perf_counter() - t0)
        next_t = max(next_t + period_s, loop.time())  # a late tick is not caught up
        if stopping:
            await asyncio.sleep(next_t - loop.time())
            continue
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout_at(next_t):
                await stop.wait()
        stopping = stop.is_set()


async def run_page_server(sink: ViewSink) -> None:
    """The page's server until cancelled; a failure of it is logged and ends only it."""
    try:
        await sink.serve()
    except Exception as exc:  # the page must never take the control loop down with it
        log.error("the operator's page stopped: %s", exc)
