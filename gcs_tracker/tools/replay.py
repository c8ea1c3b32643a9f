"""``gcs-tracker replay``: publish a scenario's targets as GPS fixes over MQTT.

The scenario is :func:`gcs_tracker.sim.scenarios.make_scenarios` with the given kind,
seed, rogue flag and ``--duration-s`` (real recordings of the trace catalogue, from
``GCS_TRACKER_TRACES`` and data/traces, or synthetic ones, by ``--source``; perturbed as
in the studies), so the offline simulator flies the very same targets
(``gcs-tracker simulate`` with that seed and duration); ``--tail-s`` lets them go on
that long after it (the demo's take-off allowance) without changing them. The group is
recentred so the targets' initial centroid sits on the geodetic origin (the vehicle's
home): the vehicle starts above the group, as in the offline loop.

Each target's fix is published at the GPS rate (``--gps-rate-hz``, 1 Hz) on
``gcs-tracker/targets/{id}/fix`` as the versioned v1 payload
(:func:`fix_schema.encode_fix`). Scenario time ``tau`` maps to the scaled clock as
``t = t0 + tau`` (``t0`` the scaled time at the start plus ``--start-delay-s``), and a
fix's GPS time stamp is that scaled time, so every peer sharing the clock (``--speed``,
``--clock-anchor-s``) agrees on it.

A lost broker is reconnected (every ~0.4 s) and the replay resumes at the epoch then due;
a broker that refuses the credentials (``--mqtt-username``, ``--mqtt-password-file`` or
``$GCS_TRACKER_MQTT__PASSWORD``; ``mqtts://`` with ``--mqtt-ca-file``), or one still
unreachable when the last fix is due, ends it with code 1.

The truth log (``--targets-log``, JSONL) holds one object per target and scenario grid point,
written as the replay goes: ``t_s`` (scaled clock), ``tau_s`` (scenario time), ``id``,
``lat_deg``, ``lon_deg``, ``east_m``, ``north_m`` (around the origin), ``rogue``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import random
import signal
import sys
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import aiomqtt
import numpy as np
import numpy.typing as npt

from gcs_tracker.clock import ScaledClock
from gcs_tracker.config.addresses import mqtt_security, parse_mqtt_url, parse_origin
from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.errors import BrokerError, BrokerRefusedError, ConfigError, GcsTrackerError
from gcs_tracker.flags import MQTT_SECURITY_FLAGS, add_flags, parser
from gcs_tracker.service.adapters.mqtt.connection import MqttSecurity, is_refusal
from gcs_tracker.service.adapters.mqtt.fix_source import retry_log_level
from gcs_tracker.service.adapters.mqtt.socket_options import TCP_NODELAY_OPTIONS
from gcs_tracker.service.domain.fix_schema import TargetFix, TargetKind, encode_fix

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: wall seconds between reconnects to a lost broker (jittered +-25 %)
RETRY_S = 0.4

# PX4 SITL's default home (Zurich); sim-vehicle, replay and the demo agree on it.
DEFAULT_ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)


@dataclass(frozen=True)
class ReplayPlan:
    """The fixes and truth of one replay, in scenario time (s from the start).

    ``ids`` (T,); ``t_fix_s`` (m,) fix times; ``fix_pos_m`` (T, m, 2) east/north around
    the origin; ``speed_m_s``, ``cog_rad`` (T, m); ``t_truth_s`` (n,) and
    ``truth_pos_m`` (T, n, 2); ``rogue`` index or None; ``kind`` what every fix
    declares (the scenario's kind: walk, bike or car), which sets its speed limit.
    """

    ids: tuple[str, ...]
    t_fix_s: FloatArray
    fix_pos_m: FloatArray
    speed_m_s: FloatArray
    cog_rad: FloatArray
    t_truth_s: FloatArray
    truth_pos_m: FloatArray
    rogue: int | None
    source: str
    kind: TargetKind | None = None


def build_plan(
    kind: str,
    seed: int,
    rogue: bool = False,
    duration_s: float = 300.0,
    source: str = "auto",
    rate_hz: float = 1.0,
    noise_m: float = 0.0,
    tail_s: float = 0.0,
) -> ReplayPlan:
    """The replay of scenario run 0 of ``make_scenarios(kind, 1, seed, ...)``, recentred.

    The scenario is drawn for ``duration_s`` and runs on ``tail_s`` beyond it
    (:func:`~gcs_tracker.sim.scenarios.make_scenario`): its first ``duration_s`` are the
    targets ``gcs-tracker simulate --seed SEED --duration-s DURATION`` flies. Noise
    (``noise_m`` per axis) is drawn from a generator seeded by ``seed`` alone.
    """
    from gcs_tracker.sim.scenarios import make_scenarios

    scenario = make_scenarios(
        kind, 1, seed, rogue=rogue, duration_s=duration_s, source=source, tail_s=tail_s
    )[0]
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    fixes = scenario.fixes(rate_hz=rate_hz, noise_m=noise_m, rng=rng)
    centre = scenario.pos_m[:, 0, :].mean(axis=0)  # the targets' initial centroid
    ids = tuple(f"t{i}" for i in range(scenario.n_targets))
    return ReplayPlan(
        ids=ids,
        t_fix_s=fixes.t_fix_s - scenario.t_s[0],
        fix_pos_m=fixes.pos_m - centre,
        speed_m_s=fixes.speed_m_s,
        cog_rad=fixes.cog_rad,
        t_truth_s=scenario.t_s - scenario.t_s[0],
        truth_pos_m=scenario.pos_m - centre,
        rogue=scenario.rogue,
        source=scenario.source,
        kind=TargetKind(scenario.kind) if scenario.kind in set(TargetKind) else None,
    )


def _latlon(origin: GeoOrigin, pos_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    enu = np.concatenate([pos_m, np.zeros((*pos_m.shape[:-1], 1))], axis=-1)
    geo = enu_to_geodetic(origin, enu)
    return geo[..., 0], geo[..., 1]


def plan_fixes(plan: ReplayPlan, origin: GeoOrigin, t0_s: float) -> Iterator[list[TargetFix]]:
    """Per fix epoch, the targets' fixes with GPS time ``t0_s + tau`` (scaled clock)."""
    lat, lon = _latlon(origin, plan.fix_pos_m)
    for k, tau in enumerate(plan.t_fix_s):
        yield [
            TargetFix(
                target_id=tid,
                t_s=t0_s + float(tau),
                lat_deg=float(lat[i, k]),
                lon_deg=float(lon[i, k]),
                speed_m_s=float(min(plan.speed_m_s[i, k], 150.0)),
                course_rad=float(plan.cog_rad[i, k] % (2 * math.pi)),
                kind=plan.kind,
            )
            for i, tid in enumerate(plan.ids)
        ]


def truth_lines(plan: ReplayPlan, origin: GeoOrigin, t0_s: float, k: int) -> list[str]:
    """The truth log lines of grid point ``k`` (one per target)."""
    lat, lon = _latlon(origin, plan.truth_pos_m[:, k, :])
    tau = float(plan.t_truth_s[k])
    return [
        json.dumps(
            {
                "t_s": t0_s + tau,
                "tau_s": tau,
                "id": tid,
                "lat_deg": float(lat[i]),
                "lon_deg": float(lon[i]),
                "east_m": float(plan.truth_pos_m[i, k, 0]),
                "north_m": float(plan.truth_pos_m[i, k, 1]),
                "rogue": plan.rogue == i,
            }
        )
        for i, tid in enumerate(plan.ids)
    ]


class FixSchedule:
    """The epochs of one replay on the wall clock, and where the replay is in them
    (:func:`replay` sends them over MQTT, ``tools/follow_me.py`` as FOLLOW_TARGET)."""

    def __init__(
        self, plan: ReplayPlan, origin: GeoOrigin, clock: ScaledClock, start_delay_s: float,
        truth: IO[str] | None,
    ) -> None:  # fmt: skip
        self.loop = asyncio.get_running_loop()
        self.plan, self.origin, self.truth = plan, origin, truth
        self.t0_s = clock.now_s() + start_delay_s
        t0_wall = self.loop.time() + clock.wall_s(start_delay_s)
        self.due_wall = [t0_wall + clock.wall_s(float(tau)) for tau in plan.t_fix_s]
        self.epochs = list(plan_fixes(plan, origin, self.t0_s))
        self.k = 0  # the next epoch to publish
        self.k_truth = 0
        self.n_sent = 0

    def skip_missed(self) -> None:
        """After a loss: skip to the latest epoch already due (fixes are perishable)."""
        now = self.loop.time()
        due = [j for j in range(self.k, len(self.epochs)) if self.due_wall[j] <= now]
        if len(due) > 1:
            log.warning("broker back: %d fix epochs missed, skipped", len(due) - 1)
            self.k = due[-1]

    def write_truth(self, tau: float) -> None:
        plan, truth = self.plan, self.truth
        if truth is None:
            return
        while self.k_truth < plan.t_truth_s.size and plan.t_truth_s[self.k_truth] <= tau:
            truth.write("\n".join(truth_lines(plan, self.origin, self.t0_s, self.k_truth)) + "\n")
            self.k_truth += 1
        truth.flush()

    async def publish(self, client: aiomqtt.Client, stop: asyncio.Event) -> None:
        """Publish each epoch at its time until the end or ``stop``; raises on a loss."""

        async def send(fix: TargetFix) -> None:
            topic, payload = encode_fix(fix)
            await client.publish(topic, payload, qos=0)

        await self.run(send, stop)

    async def run(self, send: Callable[[TargetFix], Awaitable[None]], stop: asyncio.Event) -> None:
        """``send`` each epoch's fixes at its time until the end or ``stop``."""
        while self.k < len(self.epochs):
            delay = self.due_wall[self.k] - self.loop.time()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=delay)
            if stop.is_set():
                return
            self.write_truth(float(self.plan.t_fix_s[self.k]))
            for fix in self.epochs[self.k]:
                await send(fix)
                self.n_sent += 1
            self.k += 1


async def replay(
    plan: ReplayPlan,
    host: str,
    port: int,
    origin: GeoOrigin,
    clock: ScaledClock,
    truth: IO[str] | None = None,
    start_delay_s: float = 0.0,
    stop: asyncio.Event | None = None,
    security: MqttSecurity | None = None,
    retry_s: float = RETRY_S,
) -> int:
    """Publish the plan's fixes at their scaled times; return the number published.

    A lost (or not yet running) broker is retried every ``retry_s`` (wall s, +-25 %
    jitter); the epochs that fell due meanwhile are skipped but for the latest one, and
    the replay resumes on its schedule. A broker that refuses the credentials raises
    :class:`BrokerRefusedError`.
    """
    stop = stop if stop is not None else asyncio.Event()
    options = (security or MqttSecurity()).client_options()
    schedule = FixSchedule(plan, origin, clock, start_delay_s, truth)
    failures = 0
    log.info("replaying %d targets of %s from t0=%.3f", len(plan.ids), plan.source, schedule.t0_s)
    while schedule.k < len(schedule.epochs) and not stop.is_set():
        try:
            async with aiomqtt.Client(
                host, port, timeout=5.0, socket_options=TCP_NODELAY_OPTIONS, **options
            ) as client:
                failures = 0
                schedule.skip_missed()
                log.info("MQTT connected to %s:%d at epoch %d", host, port, schedule.k)
                await schedule.publish(client, stop)
        except (aiomqtt.MqttError, OSError) as exc:
            if is_refusal(exc):
                raise BrokerRefusedError(f"MQTT broker {host}:{port} refused: {exc}") from exc
            if schedule.loop.time() > schedule.due_wall[-1]:  # nothing left to resume
                raise BrokerError(
                    f"MQTT broker {host}:{port} unreachable until the replay's end: {exc}"
                ) from exc
            delay_s = retry_s * (0.75 + 0.5 * random.random())
            failures += 1
            log.log(retry_log_level(failures), "MQTT broker %s:%d lost (%s, %d in a row); "
                    "retry in %.2f s", host, port, exc, failures, delay_s)  # fmt: skip
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=delay_s)
    log.info("replay done: %d fixes published", schedule.n_sent)
    return schedule.n_sent


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker replay``."""
    p = parser(
        "gcs-tracker replay",
        "Publish a scenario's targets as GPS fixes over MQTT, on the shared scaled clock, "
        "and write their truth log.",
    )
    home = f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_m:g}"
    own = {"--seed": 0, "--mqtt": "mqtt://127.0.0.1:1883", "--origin": home}
    names = ["--scenario", "--seed", "--rogue", "--source", "--duration-s", "--speed",
             "--clock-anchor-s", "--start-delay-s", "--tail-s", "--mqtt", *MQTT_SECURITY_FLAGS,
             "--origin", "--targets-log", "--gps-rate-hz", "--gps-noise-m",
             "--verbose"]  # fmt: skip
    add_flags(p, names, own)
    return p


def main(argv: list[str]) -> int:
    """Run the replayer; 0 when done or stopped, 1 if the broker refuses the credentials
    or stays unreachable to the replay's end (a lost broker is reconnected and the replay
    resumes), 2 for bad arguments."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s replay %(levelname)s %(message)s",
    )
    try:
        host, port = parse_mqtt_url(args.mqtt)
        security = mqtt_security(args)
        origin = parse_origin(args.origin)
        clock = ScaledClock(args.speed, _anchor(args.clock_anchor_s, args.speed))
        if not (args.duration_s > 0 and args.gps_rate_hz > 0 and args.gps_noise_m >= 0):
            raise ConfigError("need --duration-s > 0, --gps-rate-hz > 0 and --gps-noise-m >= 0")
        if not (math.isfinite(args.tail_s) and args.tail_s >= 0):
            raise ConfigError(f"--tail-s must be >= 0, got {args.tail_s!r}")
        plan = build_plan(
            args.scenario,
            args.seed,
            rogue=args.rogue,
            duration_s=args.duration_s,
            source=args.source,
            rate_hz=args.gps_rate_hz,
            noise_m=args.gps_noise_m,
            tail_s=args.tail_s,
        )
    except (GcsTrackerError, ValueError) as exc:
        print(f"gcs-tracker replay: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(_run(args, plan, (host, port, security), origin, clock))


def _anchor(anchor: float | None, speed: float) -> float:
    import time

    if anchor is None:
        if speed != 1.0:
            log.warning("--speed without --clock-anchor-s: peers will not share a clock")
        return time.time()
    return float(anchor)


async def _run(
    args: argparse.Namespace,
    plan: ReplayPlan,
    broker: tuple[str, int, MqttSecurity],
    origin: GeoOrigin,
    clock: ScaledClock,
) -> int:
    host, port, security = broker
    stop = stop_on_signals()
    try:
        with targets_log(args.targets_log) as truth:
            await replay(plan, host, port, origin, clock, truth, args.start_delay_s, stop, security)
    except (BrokerError, OSError) as exc:
        print(f"gcs-tracker replay: {exc}", file=sys.stderr)
        return 1
    return 0


def stop_on_signals() -> asyncio.Event:
    """An event that SIGINT or SIGTERM sets (not handled outside the main thread)."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(RuntimeError, ValueError):  # not the main thread
            loop.add_signal_handler(sig, stop.set)
    return stop


@contextlib.contextmanager
def targets_log(path: Path | None) -> Iterator[IO[str] | None]:
    """The truth log ``path`` opened for writing (its folder made), or None; closed after."""
    if path is None:
        yield None
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8") as truth:
        yield truth
