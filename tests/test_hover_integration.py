"""A vehicle that hovers at thrust01 0.4, over real UDP: the service's estimate holds altitude.

``sim-vehicle --hover-thrust 0.4`` (thrust-to-weight 2.5) as a subprocess, the service
(the real core Tracker, MavlinkLink, no targets: the tracker holds the position it was at)
at twice real time (a speed this shared machine holds: the service's 1 s stale-command
limit is 0.5 s of wall time here, see tests/test_demo_integration.py). With the
hover-thrust estimate the altitude stays within 1 m of the held one and the estimate
within 0.03 of 0.4; with it off (flying 0.5 as configured) the same run sits metres
above the held altitude -- so the test can fail.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from lead_fix import LeadFixSource
from sim_vehicle_process import sim_vehicle

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.tracker import Tracker
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.hover_thrust import HoverThrustConfig
from sim_vehicle.cli import _settings, build_parser
from sim_vehicle.errors import ParamError

TRUST_ALL = ("*",)  # every id trusted from its first fix: these tests are about the loop

SPEED = 2.0
HOVER_TRUE = 0.4
START_ALT_M = 15.0
TRACK_S = 36.0  # simulated seconds of hover hold under our commands
SETTLED_S = 16.0  # ... judged after this long

HOME = GeoOrigin(47.397742, 8.545594, 488.0)  # sim-vehicle's default home


_Sink = MemoryStatusSink


async def _hover_hold(
    estimate: bool, offset_free: bool = True
) -> tuple[np.ndarray, np.ndarray, TrackerService, _Sink]:
    """(tracking time s, altitude error m) sampled through the run, the service, its status.

    ``offset_free``: the tracking cycle's own disturbance estimate (core/disturbance.py).
    """
    config = ServiceConfig(
        start_alt_m=START_ALT_M,
        status_rate_hz=2.0,
        origin_mode="fixed",
        origin=HOME,
        max_duration_s=TRACK_S,
        hover_thrust01=0.5,
        hover_estimator=HoverThrustConfig(initial01=0.5) if estimate else None,
    )
    tracker = Tracker(TrackerParams(offset_free=offset_free), np.random.default_rng(0))
    sink = _Sink()
    async with sim_vehicle(SPEED, "--hover-thrust", str(HOVER_TRUE)) as port:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        async with link:
            clock = ScaledClock(speed=SPEED, anchor_s=time.time())
            source = LeadFixSource(clock, HOME)  # the first admitted fix takes it up
            svc = TrackerService(
                tracker,
                link,
                source,
                FixGate(GateConfig(allow=TRUST_ALL)),
                sink,
                config,
                clock,
            )
            source.admitted = svc.state.fix_admitted.is_set
            task = asyncio.create_task(svc.run())
            t0: float | None = None
            ts, errs = [], []
            while not task.done():
                out, telem = svc.last_output, svc.telemetry
                if svc.tracking and out is not None and telem is not None:
                    now = svc.clock.now_s()
                    t0 = now if t0 is None else t0
                    ts.append(now - t0)
                    errs.append(telem.height_m - float(out.z_plan_m))
                await asyncio.sleep(0.05)
            assert task.result() == ExitReason.STOPPED
    return np.asarray(ts), np.asarray(errs), svc, sink


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_estimate_holds_altitude_on_a_vehicle_hovering_at_0_4() -> None:
    ts, errs, svc, sink = await _hover_hold(estimate=True)
    settled = np.abs(errs[ts > SETTLED_S])
    print(f"estimate {svc.hover_thrust01:.4f}; |alt error| after {SETTLED_S} s max "
          f"{settled.max():.2f} m, all-run max {np.abs(errs).max():.2f} m")  # fmt: skip
    assert settled.size > 50
    assert settled.max() < 1.0, settled.max()
    assert abs(svc.hover_thrust01 - HOVER_TRUE) < 0.03
    assert svc.hover is not None and svc.hover.counters["updates"] > 100
    assert svc.hover.counters["non_finite"] == 0
    last = sink.docs[-1]
    assert last["hover_thrust01"] == pytest.approx(svc.hover_thrust01, abs=1e-3)
    assert abs(last["hover_thrust01"] - HOVER_TRUE) < 0.03


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_without_any_estimate_the_same_vehicle_drifts() -> None:
    """Neither the service's hover estimate nor the cycle's offset-free estimate."""
    ts, errs, svc, sink = await _hover_hold(estimate=False, offset_free=False)
    settled = errs[ts > SETTLED_S]
    print(f"no estimate: alt error after {SETTLED_S} s mean {settled.mean():.2f} m")
    assert settled.size > 50
    assert np.median(settled) > 1.5  # 0.5 flies 1.25 g at T = 0: it sits metres above
    assert svc.hover_thrust01 == 0.5 and sink.docs[-1]["hover_thrust01"] == 0.5


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_the_offset_free_cycle_alone_takes_out_the_hover_error() -> None:
    """Without the service's estimate the vertical disturbance estimate removes the offset."""
    ts, errs, svc, _ = await _hover_hold(estimate=False, offset_free=True)
    settled = np.abs(errs[ts > SETTLED_S])
    assert settled.size > 50
    assert np.median(settled) < 1.0, np.median(settled)
    assert svc.hover_thrust01 == 0.5


def test_sim_vehicle_hover_thrust_option() -> None:
    _, _, params = _settings(build_parser().parse_args(["--hover-thrust", "0.4"]))
    assert params.hex.thrust_to_weight == pytest.approx(2.5)
    assert params.hex.hover_thrust01 == pytest.approx(0.4)
    _, _, default = _settings(build_parser().parse_args([]))
    assert default.hex.hover_thrust01 == 0.5
    for bad in ("0", "1.2", "nan", "0.05"):  # 0.05: below the autopilot's idle thrust
        with pytest.raises(ParamError):
            _settings(build_parser().parse_args(["--hover-thrust", bad]))
