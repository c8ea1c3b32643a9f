"""Fuzzing the fix path: MQTT payloads through parse, gate and intake into the tracker.

Each input is a (topic, payload) pair: a valid native or OwnTracks fix of one of a
pool of targets, mutated with probability one half (byte flips, truncation, huge or
non-finite numbers, denormals, deep nesting, huge strings and ids, unicode, wrong
types, duplicated keys, odd topics). It goes through the real :class:`FixIntake`
(``parse_fix`` then :class:`FixGate`) whose accepted fixes become the core
:class:`Tracker`'s ``add_fix`` in the local plane, as the service's intake does;
gate ticks (stale and dropped targets) and tracker steps are interleaved on a fake
receiver clock. After every input the invariants of :func:`_check` must hold.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import random
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.core.params import CameraParams, EstimatorParams, TrackerParams
from gcs_tracker.core.tracker import Tracker, VehicleObservation
from gcs_tracker.errors import InputError
from gcs_tracker.service.app.fix_intake import REFUSED_BY_TRACKER, FixIntake
from gcs_tracker.service.domain.fix_gate import (
    EventKind,
    FixGate,
    GateConfig,
    TargetEvent,
    TargetRecord,
    TargetState,
)
from gcs_tracker.service.domain.fix_schema import RejectReason, TargetFix
from gcs_tracker.service.ports import RawMessage
from gcs_tracker.tools.fuzz_findings import TargetReport, all_finite

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
T0_S = 1_800_000_000.0  # the fake receiver clock's start (Unix seconds)
MAX_TARGETS = 12  # the gate's cap, small so that floods of ids hit it
STEP_EVERY = 25  # a tracker step every this many inputs
POOL = [f"t{i}" for i in range(10)] + ["alice/phone", "bob/watch", "carol/bike"]
_REASONS = {str(r) for r in RejectReason}

ODD_NUMBERS = ["NaN", "Infinity", "-Infinity", "1e400", "-1e400", "-0.0", "4.9e-324",
               "1e308", "-1e308", "123456789012345678901234567890", "0x10", "1_0", ".5",
               "01", "+1", "1e", "--1", "2.2250738585072014e-308"]  # fmt: skip
ODD_VALUES: list[object] = [None, True, False, "", "47.0", [], {}, [1.0], {"a": 1},
                            "\u0000", "\ud800", "\u202e", "é" * 100, 10**30, -(10**30)]  # fmt: skip
ODD_TOPICS = ["", "/", "#", "+", "gcs-tracker/targets/+/fix", "gcs-tracker/targets/#",
              "gcs-tracker/targets//fix", "gcs-tracker/targets/t1/fix/", "gcs-tracker/targets/t1",
              "gcs-tracker/targets/t1/fix/extra", "/gcs-tracker/targets/t1/fix",
              "GCS-TRACKER/targets/t1/fix", "owntracks/a", "owntracks/a/b/c", "owntracks//b",
              "owntracks/+/+", "owntracks/#", "owntracks/a/\u0000", "owntracks/ä/b",
              "gcs-tracker/targets/t\u00e91/fix", "gcs-tracker/targets/" + "x" * 65 + "/fix",
              "gcs-tracker/targets/" + "y" * 10_000 + "/fix", "owntracks/" + "u" * 65 + "/d",
              "gcs-tracker/targets/t1/fix\u0000", "gcs-tracker/targets/ t1/fix"]  # fmt: skip


class _NoMessages:
    """The intake's source: unused, messages are handed to :meth:`FixIntake.handle`."""

    async def messages(self) -> AsyncIterator[RawMessage]:
        return
        yield  # an async generator with no items

    async def wait_connected(self) -> None:
        return None

    async def wait_disconnected(self) -> None:
        await asyncio.Event().wait()  # never lost


@dataclass
class FixFuzzState:
    """The fix path under test and the fuzzer's own record of what it accepted."""

    now_s: float = T0_S
    last_accepted_t_s: dict[str, float] = field(default_factory=dict)
    last_gen_t_s: dict[str, float] = field(default_factory=dict)
    tracker_refusals: list[str] = field(default_factory=list)
    n_steps: int = 0
    n_released: int = 0  # held first fixes handed over when a second fix confirmed them

    def __post_init__(self) -> None:
        params = TrackerParams(camera=CameraParams(), estimator=EstimatorParams(n_particles=16))
        self.tracker = Tracker(params, np.random.default_rng(0))
        self.gate = FixGate(GateConfig(max_targets=MAX_TARGETS))
        self.intake = FixIntake(
            _NoMessages(), self.gate, self._on_fix, on_event=self._on_event, clock=self._clock
        )

    def _clock(self) -> float:
        return self.now_s

    def _on_fix(self, fix: TargetFix) -> None:
        east, north, _ = geodetic_to_enu(ORIGIN, fix.lat_deg, fix.lon_deg)
        self.tracker.add_fix(fix.target_id, fix.t_s, np.array([east, north]),
                             fix.speed_m_s, fix.course_rad)  # fmt: skip

    def _on_event(self, event: TargetEvent) -> None:
        if event.kind is EventKind.NEW and event.first_fix is not None:
            self.n_released += 1
        try:
            if event.kind is EventKind.STALE:
                self.tracker.mark_stale(event.target_id)
            elif event.kind is EventKind.DROPPED:
                self.tracker.drop(event.target_id)
        except InputError as exc:
            self.tracker_refusals.append(f"{event.kind} of {event.target_id}: {exc}")
        if event.kind is EventKind.DROPPED:
            self.last_accepted_t_s.pop(event.target_id, None)

    def step(self) -> list[str]:
        """One tracker step over the origin; what is wrong with its output."""
        obs = VehicleObservation(self.now_s, np.array([0.0, 0.0, 30.0]), np.zeros(3), 0.0, 0.0)
        out = self.tracker.step(obs)
        self.n_steps += 1
        c = out.command
        if not all_finite((c.phi_rad, c.theta_rad, c.thrust, out.u_raw, out.x_k)):
            return [f"non-finite tracker output: {c}, u_raw {out.u_raw}"]
        return []


# ---------------------------------------------------------------- input generation
def _valid(rng: random.Random, st: FixFuzzState) -> tuple[str, dict[str, object], bool]:
    """A well-formed message of a pool target (topic, body, OwnTracks?); times mostly new."""
    tid = rng.choice(POOL) if rng.random() < 0.9 else f"x{rng.randrange(10_000)}"
    last = st.last_gen_t_s.get(tid, st.now_s - rng.uniform(0.0, 3.0))
    r = rng.random()
    if r < 0.8:
        t_s = max(last, st.now_s - 5.0) + rng.uniform(0.05, 1.5)
    elif r < 0.9:
        t_s = last  # a duplicate
    else:
        t_s = st.now_s + rng.uniform(-60.0, 10.0)
    t_s = min(t_s, st.now_s + 1.5) if r < 0.8 else t_s
    st.last_gen_t_s[tid] = max(last, t_s)
    lat = ORIGIN.lat_deg + rng.uniform(-0.005, 0.005)
    lon = ORIGIN.lon_deg + rng.uniform(-0.005, 0.005)
    if "/" in tid:
        body: dict[str, object] = {"_type": "location", "lat": lat, "lon": lon, "tst": int(t_s)}
        if rng.random() < 0.5:
            body.update(vel=rng.uniform(-1.0, 60.0), cog=rng.uniform(-1.0, 360.0))
            body.update(acc=rng.uniform(0, 50), alt=rng.uniform(400, 600), batt=80, tid="ph")
        return f"owntracks/{tid}", body, True
    body = {"v": 1, "lat_deg": lat, "lon_deg": lon}
    if rng.random() < 0.8:
        body["t_gps_s"] = t_s
    else:
        body["time"] = _iso(t_s, rng)
    if rng.random() < 0.6:
        body.update(speed_m_s=rng.uniform(0.0, 20.0), course_deg=rng.uniform(0.0, 360.0))
    if rng.random() < 0.3:
        body.update(alt_m=rng.uniform(400, 600), accuracy_m=rng.uniform(0.0, 30.0))
    return f"gcs-tracker/targets/{tid}/fix", body, False


def _iso(t_s: float, rng: random.Random) -> str:
    whole = math.floor(t_s)
    frac = f"{t_s - whole:.6f}"[1:]
    hours = rng.choice([0, 0, 2, -5])
    stamp = np.datetime64(int(whole + hours * 3600), "s").astype(str)
    zone = "Z" if hours == 0 else f"{'+' if hours > 0 else '-'}{abs(hours):02d}:00"
    return f"{stamp}{frac}{zone}"


def _mutate_body(rng: random.Random, body: dict[str, object]) -> tuple[str, bytes]:
    keys = list(body)
    key = rng.choice(keys)
    kind = rng.randrange(9)
    if kind == 0:  # an odd number literal in place of a value
        text = json.dumps(body).replace(json.dumps(body[key]), rng.choice(ODD_NUMBERS), 1)
        return "odd_number", text.encode()
    if kind == 1:  # a wrong type
        body[key] = rng.choice(ODD_VALUES)
        return "wrong_type", _dumps(body)
    if kind == 2:
        del body[key]
        return "missing_key", _dumps(body)
    if kind == 3:
        body[rng.choice(["extra", "V", "lat", "t_gps_s", "time", "_type", "lat_deg\u0000"])] = 1.0
        return "extra_key", _dumps(body)
    if kind == 4:  # duplicated key: the second value wins or is refused, never crashes
        text = json.dumps(body)[:-1] + f', "{key}": {rng.choice(ODD_NUMBERS[:8])}}}'
        return "duplicate_key", text.encode()
    if kind == 5:
        depth = rng.choice([10, 100, 1000, 5000])
        body[key] = json.loads("[" * min(depth, 500) + "]" * min(depth, 500))
        text = json.dumps(body) if depth <= 500 else "[" * depth + "]" * depth
        return "deep_nesting", text.encode()
    if kind == 6:
        body[key] = rng.choice(["a" * rng.randrange(1, 5000), "\U0001f600" * 1000, "é" * 2000])
        return "huge_string", _dumps(body)
    if kind == 7:
        body[key] = rng.choice([1e308, -1e308, 5e-324, -0.0, 1e11 + 1, 10**20, 2**63, -1])
        return "extreme_number", _dumps(body)
    return "not_an_object", rng.choice([b"[]", b"null", b"1", b'"x"', b"", b"{", b"}"])


def _dumps(body: dict[str, object]) -> bytes:
    return json.dumps(body, ensure_ascii=False).encode("utf-8", "surrogatepass")


def _mutate_bytes(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    buf = bytearray(data)
    kind = rng.randrange(5)
    if kind == 0 and buf:
        for _ in range(rng.randint(1, 4)):
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        return "bit_flip", bytes(buf)
    if kind == 1 and buf:
        return "truncate", bytes(buf[: rng.randrange(len(buf))])
    if kind == 2:
        return "random_bytes", rng.randbytes(rng.randrange(0, 300))
    if kind == 3:
        return "oversize", bytes(buf) + b" " * rng.choice([4096, 5000, 100_000])
    return "invalid_utf8", bytes(buf).replace(b'"', b'"\xff\xfe', 1)


def generate(seed: int, index: int, st: FixFuzzState) -> tuple[str, str, bytes]:
    """Input ``index`` of run ``seed``: (mutation name, topic, payload)."""
    rng = random.Random(f"fix:{seed}:{index}")
    topic, body, _ = _valid(rng, st)
    r = rng.random()
    if r < 0.5:
        return "valid", topic, _dumps(body)
    if r < 0.78:
        mutation, payload = _mutate_body(rng, body)
    elif r < 0.92:
        mutation, payload = _mutate_bytes(rng, _dumps(body))
    else:
        return "odd_topic", rng.choice(ODD_TOPICS), _dumps(body)
    return mutation, topic, payload


# ---------------------------------------------------------------- the run
def _refusal_changed(after: Mapping[str, TargetRecord], before: Mapping[str, TargetRecord]) -> bool:
    """Whether a refused fix changed what it must not: a target's accepted fixes, or its
    state other than into ``conflict`` (refusals are the evidence of two streams), and the
    set of targets (``last_seen_s`` moves with every fix, refused or not)."""
    if set(after) != set(before):
        return True
    for tid, a in after.items():
        b = before[tid]
        if (a.last_fix_t_s, a.n_accepted, a.lat_deg, a.lon_deg, a.kind) != (
            b.last_fix_t_s, b.n_accepted, b.lat_deg, b.lon_deg, b.kind,
        ):  # fmt: skip
            return True
        if a.state is not b.state and a.state is not TargetState.CONFLICT:
            return True
    return False


def _check(st: FixFuzzState, before: dict[str, int], result: TargetFix | None,
           gate_before: Mapping[str, TargetRecord], released_before: int = 0
           ) -> list[str]:  # fmt: skip
    """The invariants after one input: the broken ones, described."""
    broken = []
    c = st.intake.counters
    n_out = c["accepted"] + c["rejected"] + c[REFUSED_BY_TRACKER]
    if c["received"] + st.n_released != n_out:
        broken.append(
            f"received {c['received']} + released {st.n_released} != "
            f"accepted+rejected+refused {n_out}"
        )
    changed = [k for k in ("accepted", "rejected", REFUSED_BY_TRACKER) if c[k] != before[k]]
    released = st.n_released - released_before
    if len(changed) != 1 or c[changed[0]] != before[changed[0]] + 1 + released:
        broken.append(f"one input moved counters {changed}")
    rejections = st.gate.rejections
    if sum(rejections.values()) != c["rejected"]:
        broken.append(f"rejections by reason {dict(rejections)} != rejected {c['rejected']}")
    if not set(rejections) <= _REASONS:
        broken.append(f"unknown reasons {set(rejections) - _REASONS}")
    if st.gate.n_accepted + st.n_released != c["accepted"] + c[REFUSED_BY_TRACKER]:
        broken.append("gate accepted count != intake accepted + refused by tracker")
    if c[REFUSED_BY_TRACKER] != before[REFUSED_BY_TRACKER]:
        broken.append(f"the gate admitted a fix the tracker refused: {st.intake.last_rejection}")
    if (
        result is None
        and c["rejected"] != before["rejected"]
        and _refusal_changed(st.gate.targets, gate_before)
    ):
        broken.append("a rejected fix changed the gate's targets")
    if result is not None:
        last = st.last_accepted_t_s.get(result.target_id)
        if last is not None and not result.t_s > last:
            broken.append(f"{result.target_id}: accepted t={result.t_s} after t={last}")
        st.last_accepted_t_s[result.target_id] = result.t_s
    return broken + _check_tracker(st, result.target_id if result is not None else None)


def _check_tracker(st: FixFuzzState, changed: str | None = "*") -> list[str]:
    """The tracker agrees with the gate, within the cap; estimates (``changed``'s) finite."""
    broken = []
    estimates = st.tracker.estimates
    if len(st.gate.targets) > MAX_TARGETS or len(estimates) > MAX_TARGETS:
        broken.append(f"{len(st.gate.targets)} gate / {len(estimates)} tracker targets > cap")
    if set(estimates) != set(st.gate.targets):
        broken.append(f"tracker {sorted(estimates)} != gate {sorted(st.gate.targets)}")
    for tid, est in estimates.items():
        if (changed == "*" or tid == changed) and not all_finite(est):
            broken.append(f"estimate of {tid} not finite: {est}")
    if st.tracker_refusals:
        broken.append("tracker refused a gate event: " + st.tracker_refusals.pop())
        st.tracker_refusals.clear()
    return broken


def run(n_inputs: int, seed: int, out: Path, progress: Callable[[int], None] | None = None
        ) -> TargetReport:  # fmt: skip
    """Drive ``n_inputs`` generated messages through the fix path."""
    st = FixFuzzState()
    report = TargetReport("fix", seed, out)  # its clock starts now, after the set-up
    quiet = logging.getLogger("gcs_tracker.service.app.fix_intake")
    level, quiet.level = quiet.level, logging.ERROR  # a warning per refusal otherwise
    for index in range(n_inputs):
        tick_rng = random.Random(f"clock:{seed}:{index}")
        st.now_s += tick_rng.uniform(0.0, 0.2) if tick_rng.random() > 0.002 else 70.0
        mutation, topic, payload = generate(seed, index, st)
        report.mutations[mutation] += 1
        before = dict(st.intake.counters)
        gate_before = st.gate.targets
        released_before = st.n_released
        report.n_inputs += 1
        try:
            result = st.intake.handle(RawMessage(topic, payload))
            broken = _check(st, before, result, gate_before, released_before)
            if tick_rng.random() < 0.05:
                st.intake.tick()
                broken += _check_tracker(st)
            if index % STEP_EVERY == STEP_EVERY - 1:
                broken += st.step()
        except Exception as exc:  # the finding this tool exists for
            report.record("crash", index, mutation, f"{type(exc).__name__}: {exc}", payload, topic)
            st = FixFuzzState(now_s=st.now_s)  # a fresh path: the old one may be broken
            continue
        outcome = "accepted" if result is not None else (st.intake.last_rejection or ("?",))[0]
        report.outcomes[str(outcome)] += 1
        for what in broken:
            report.record("corruption", index, mutation, what, payload, topic)
        if progress is not None:
            progress(index)
    quiet.setLevel(level)
    report.outcomes["tracker_steps"] = st.n_steps
    return report.finish()
