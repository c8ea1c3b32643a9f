"""The gate's trust and plausibility: allow-list, id length, speed, radius, skew, conflict.

Properties (hypothesis) against independent computations: distances from
``core.geodesy`` (pymap3d's ENU, not the gate's haversine), the allow-list from
``fnmatch.fnmatchcase`` per pattern, and ordering from the accepted fixes themselves.
"""

from __future__ import annotations

import fnmatch
import logging
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic, geodetic_to_enu
from gcs_tracker.errors import FixRejectedError
from gcs_tracker.service.app.rejection_log import RateLimitedLog
from gcs_tracker.service.domain.fix_gate import (
    EventKind,
    FixGate,
    GateConfig,
    TargetEvent,
    TargetState,
)
from gcs_tracker.service.domain.fix_plausibility import PlausibilityConfig
from gcs_tracker.service.domain.fix_schema import TargetFix, TargetKind
from gcs_tracker.service.domain.target_conflict import ConflictConfig

T0 = 1_700_000_000.0
HOME = GeoOrigin(47.3977, 8.5456)
REF = (HOME.lat_deg, HOME.lon_deg)
LISTED = ("walker-*", "car-1")


def at(
    tid: str, t_s: float, east_m: float, north_m: float, kind: TargetKind | None = None
) -> TargetFix:
    lat, lon, _ = enu_to_geodetic(HOME, [east_m, north_m, 0.0])
    return TargetFix(tid, t_s, float(lat), float(lon), kind=kind)


def refusal(gate: FixGate, fix: TargetFix, now_s: float) -> str | None:
    try:
        gate.admit(fix, now_s, REF)
    except FixRejectedError as exc:
        return exc.reason
    return None


ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789-_.", min_size=1, max_size=20)


# ------------------------------------------------------------------------- allow-list


@settings(max_examples=200, deadline=None)
@given(flood=st.lists(ids, min_size=0, max_size=300), every=st.integers(1, 50))
def test_a_flood_of_unknown_ids_never_locks_out_a_listed_target(
    flood: list[str], every: int
) -> None:
    gate = FixGate(GateConfig(allow=LISTED, max_targets=3), salt=1)
    listed = ["walker-1", "walker-2", "car-1"]
    t = T0
    accepted: dict[str, list[float]] = {tid: [] for tid in listed}
    for i, tid in enumerate(flood):
        t += 0.01
        expect_listed = any(fnmatch.fnmatchcase(tid, p) for p in LISTED)
        reason = refusal(gate, at(tid, t, 0.0, 0.0), t)
        if not expect_listed:
            assert reason == "not_allowed"
            assert tid not in gate.targets
        if i % every == 0:
            for k, lid in enumerate(listed):
                fix = at(lid, t, 5.0 * k, 0.0)
                if refusal(gate, fix, t) is None:
                    accepted[lid].append(t)
    # every listed target got in and every in-order fix of it was accepted
    for lid in listed:
        if len(flood) > 0:
            assert accepted[lid], lid
        assert accepted[lid] == sorted(set(accepted[lid]))
    assert set(gate.targets) <= set(listed) | {t for t in flood if gate.is_listed(t)}


def test_unlisted_ids_are_refused_and_cost_nothing() -> None:
    gate = FixGate(GateConfig(allow=LISTED), salt=1)
    reasons = set()
    for k in range(100_000):
        reasons.add(refusal(gate, TargetFix(f"fake{k}", T0, HOME.lat_deg, HOME.lon_deg), T0))
    assert reasons == {"not_allowed"}
    assert gate.targets == {}
    assert gate.rejections == {"not_allowed": 100_000}
    assert gate.admit(at("walker-7", T0, 0.0, 0.0), T0, REF)[0].kind is EventKind.NEW


def test_without_an_allow_list_a_second_fix_confirms_a_newcomer() -> None:
    gate = FixGate(GateConfig(), salt=1)
    first = at("x", T0, 0.0, 0.0)
    assert refusal(gate, first, T0) == "unconfirmed"
    assert gate.targets == {}
    assert refusal(gate, at("x", T0, 1.0, 0.0), T0) == "unconfirmed"  # not later: still held
    events = gate.admit(at("x", T0 + 1, 1.0, 0.0), T0 + 1, REF)
    assert events == [TargetEvent(T0 + 1, "x", EventKind.NEW, T0 + 1, first_fix=first)]
    assert gate.targets["x"].n_accepted == 2


def test_an_implausible_second_fix_does_not_confirm_but_restarts_the_candidate() -> None:
    gate = FixGate(GateConfig(), salt=1)
    refusal(gate, at("x", T0, 0.0, 0.0, TargetKind.WALK), T0)
    assert refusal(gate, at("x", T0 + 1, 60.0, 0.0, TargetKind.WALK), T0 + 1) == "implausible_speed"
    events = gate.admit(at("x", T0 + 2, 64.0, 0.0, TargetKind.WALK), T0 + 2, REF)
    assert events[0].first_fix is not None and events[0].first_fix.t_s == T0 + 1


def test_a_candidate_expires() -> None:
    gate = FixGate(GateConfig(candidate_ttl_s=5.0), salt=1)
    refusal(gate, at("x", T0, 0.0, 0.0), T0)
    assert refusal(gate, at("x", T0 + 6, 0.0, 0.0), T0 + 6) == "unconfirmed"


@pytest.mark.parametrize("salt", [1, 2, 3])
def test_one_shot_flood_does_not_lock_out_a_newcomer_without_an_allow_list(salt: int) -> None:
    # 1024 slots, 300 made-up ids between two fixes of the newcomer: it survives a
    # second in its slot with probability exp(-300 / 1024) = 0.75 per attempt
    gate = FixGate(GateConfig(candidate_slots=1024, max_targets=4), salt=salt)
    rng = random.Random(salt)
    t = T0
    confirmed_after = None
    for second in range(20):
        for _ in range(300):
            t += 1.0 / 300
            refusal(gate, at(f"fake{rng.getrandbits(48)}", t, 0.0, 0.0), t)
        if refusal(gate, at("genuine", T0 + second, 1.0 * second, 0.0), t) is None:
            confirmed_after = second
            break
    assert confirmed_after is not None and confirmed_after <= 8
    assert set(gate.targets) == {"genuine"}  # no made-up id became a target


# ------------------------------------------------------------------ plausibility, skew


@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from([None, *TargetKind]),
    dt_s=st.floats(0.05, 120.0),
    heading=st.floats(0.0, 2 * math.pi),
    speed_factor=st.floats(0.0, 2.0),
)
def test_speed_limit_by_kind_against_the_last_accepted_fix(
    kind: TargetKind | None, dt_s: float, heading: float, speed_factor: float
) -> None:
    cfg = PlausibilityConfig()
    limit = cfg.speed_limit_m_s(kind)
    assert limit == {None: 70.0, "walk": 8.0, "bike": 25.0, "car": 70.0}[kind]
    gate = FixGate(GateConfig(allow=("*",), max_age_s=1e6, drop_after_s=3e6), salt=1)
    gate.admit(at("a", T0, 100.0, 100.0, kind), T0, REF)
    d_m = speed_factor * (limit * dt_s + cfg.position_slack_m)
    if 0.995 < speed_factor < 1.005:
        return  # the two distance computations differ by far less than this band
    e, n = 100.0 + d_m * math.sin(heading), 100.0 + d_m * math.cos(heading)
    fix = at("a", T0 + dt_s, e, n, kind)
    lat, lon = fix.lat_deg, fix.lon_deg
    east, north, _ = geodetic_to_enu(HOME, lat, lon)  # independent distance (pymap3d)
    true_d = math.hypot(east - 100.0, north - 100.0)
    expected = None if true_d <= limit * dt_s + cfg.position_slack_m else "implausible_speed"
    if true_d > cfg.max_distance_m - 200:  # would also be far from home
        return
    assert refusal(gate, fix, T0 + dt_s) == expected


def test_a_60_m_jump_is_refused_and_does_not_poison_the_next_fix() -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    walk = TargetKind.WALK
    gate.admit(at("a", T0, 0.0, 0.0, walk), T0, REF)
    assert refusal(gate, at("a", T0 + 1, 60.0, 0.0, walk), T0 + 1) == "implausible_speed"
    assert refusal(gate, at("a", T0 + 2, 2.0, 0.0, walk), T0 + 2) is None  # from (0, 0)
    assert gate.targets["a"].last_fix_t_s == T0 + 2


def test_after_a_long_gap_the_allowance_grows_with_the_time() -> None:
    gate = FixGate(GateConfig(allow=("*",), stale_after_s=5, drop_after_s=300), salt=1)
    walk = TargetKind.WALK
    gate.admit(at("a", T0, 0.0, 0.0, walk), T0, REF)
    gate.tick(T0 + 100)  # stale meanwhile
    assert refusal(gate, at("a", T0 + 100, 805.0, 0.0, walk), T0 + 100) is None  # 8*100+10
    events = gate.tick(T0 + 100.1)
    assert gate.targets["a"].state is TargetState.ACTIVE and events == []


def test_kind_is_pinned_at_the_first_fix() -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    gate.admit(at("a", T0, 0.0, 0.0, TargetKind.WALK), T0, REF)
    assert refusal(gate, at("a", T0 + 1, 50.0, 0.0, TargetKind.CAR), T0 + 1) == "kind_changed"
    assert refusal(gate, at("a", T0 + 1, 1.0, 0.0), T0 + 1) is None  # undeclared: the pinned kind


@pytest.mark.parametrize("east_m", [4_900.0, 5_100.0, 5_000_000.0])
def test_too_far_from_the_reference(east_m: float) -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    expected = None if east_m < 5_000.0 else "too_far"
    lat, lon = enu_to_geodetic(HOME, [east_m, 0.0, 0.0])[:2] if east_m < 1e6 else (4.9e-324, 8.5)
    fix = TargetFix("a", T0, float(lat), float(lon))
    assert refusal(gate, fix, T0) == expected  # a first fix is judged by the radius only
    assert gate.admit(at("b", T0, 0.0, 0.0), T0, None)  # no reference yet: no radius check


@settings(max_examples=200, deadline=None)
@given(ahead_s=st.floats(-5.0, 5.0))
def test_skew_from_the_future_is_half_a_second(ahead_s: float) -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    expected = "from_future" if ahead_s > 0.5 else None
    assert refusal(gate, at("a", T0 + ahead_s, 0.0, 0.0), T0) == expected


# ------------------------------------------------------------------------- conflict


def test_a_spoofer_1_9_s_ahead_puts_the_target_in_conflict_within_3_s() -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    gate.admit(at("a", T0, 0.0, 0.0), T0 + 0.1, REF)
    conflict_at = None
    for k in range(1, 10):
        now = T0 + k + 0.1
        if refusal(gate, at("a", T0 + k, 1.0 * k, 0.0), now) is None:  # genuine
            pass
        spoof_now = now + 0.3
        refusal(gate, at("a", spoof_now + 1.9, 300.0, 0.0), spoof_now)  # the fake group
        events = gate.drain_events()
        if events:
            assert [e.kind for e in events] == [EventKind.CONFLICT]
            assert "from_future" in (events[0].reason or "")
            conflict_at = spoof_now
            break
    assert conflict_at is not None and conflict_at - (T0 + 1.4) <= 3.0
    assert gate.targets["a"].state is TargetState.CONFLICT
    assert gate.conflict_counts("a") == {"from_future": 3}
    assert refusal(gate, at("a", T0 + 20, 20.0, 0.0), T0 + 20) == "conflict"  # never followed
    assert [e.kind for e in gate.tick(T0 + 1000)] == []  # and stays so (no release set)


def test_a_spoofer_just_inside_the_skew_is_caught_by_the_genuine_refusals() -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    gate.admit(at("a", T0, 0.0, 0.0), T0 + 0.1, REF)
    kinds = []
    for k in range(1, 10):
        now = T0 + k + 0.1
        for fix, t in (
            (at("a", T0 + k, 1.0 * k, 0.0), now),
            (at("a", now + 0.4, 300.0, 0.0), now + 0.05),
        ):
            refusal(gate, fix, t)
            kinds += [e.kind for e in gate.drain_events()]
    assert kinds == [EventKind.CONFLICT]


def test_alternating_positions_that_each_pass_are_a_conflict() -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    results = []
    for k in range(12):
        east = 0.0 if k % 2 == 0 else 25.0  # 25 m apart, 0.5 s apart: each jump passes
        results.append(
            refusal(gate, at("a", T0 + 0.5 * k, east, 0.0, TargetKind.CAR), T0 + 0.5 * k)
        )
    assert "conflict" in results
    assert gate.targets["a"].state is TargetState.CONFLICT
    assert gate.conflict_counts("a")["reversal"] == 3


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_an_honest_noisy_target_is_never_in_conflict(seed: int) -> None:
    rng = np.random.default_rng(seed)
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    for k in range(60):  # a walker at 1.4 m/s with 3 m GPS noise, reordered now and then
        t = T0 + k
        noise = rng.normal(0.0, 3.0, 2)
        refusal(gate, at("a", t, 1.4 * k + noise[0], noise[1], TargetKind.WALK), t + 0.2)
    assert gate.targets["a"].state is not TargetState.CONFLICT


def test_a_target_whose_clock_runs_ahead_goes_stale_not_into_conflict() -> None:
    gate = FixGate(GateConfig(allow=("*",)), salt=1)
    gate.admit(at("a", T0, 0.0, 0.0), T0, REF)
    for k in range(1, 10):
        assert refusal(gate, at("a", T0 + k + 1.0, 0.0, 0.0), T0 + k) == "from_future"
    assert gate.drain_events() == []
    assert [e.kind for e in gate.tick(T0 + 10)] == [EventKind.STALE]


def test_conflict_release_after_a_quiet_time_when_configured() -> None:
    cfg = GateConfig(allow=("*",), conflict=ConflictConfig(release_after_s=30.0))
    gate = FixGate(cfg, salt=1)
    for k in range(12):
        refusal(gate, at("a", T0 + 0.5 * k, 0.0 if k % 2 else 25.0, 0.0), T0 + 0.5 * k)
    assert gate.targets["a"].state is TargetState.CONFLICT
    assert [e.kind for e in gate.drain_events()] == [EventKind.CONFLICT]
    assert gate.tick(T0 + 20) == []
    assert [e.kind for e in gate.tick(T0 + 40)] == [EventKind.DROPPED]
    assert gate.admit(at("a", T0 + 40, 0.0, 0.0), T0 + 40, REF)[0].kind is EventKind.NEW


# ---------------------------------------------------------------- ordering, all on


@settings(max_examples=150, deadline=None)
@given(
    ops=st.lists(
        st.tuples(
            st.sampled_from(["walker-1", "walker-2", "fake", "x"]),
            st.floats(-3.0, 3.0),  # GPS time relative to the clock
            st.floats(-80.0, 80.0),  # east offset
            st.floats(0.0, 3.0),  # clock advance
        ),
        max_size=200,
    ),
    listed=st.booleans(),
)
def test_no_accepted_fix_is_ever_out_of_order(
    ops: list[tuple[str, float, float, float]], listed: bool
) -> None:
    gate = FixGate(GateConfig(allow=LISTED if listed else ()), salt=1)
    now = T0
    newest: dict[str, float] = {}
    for tid, ahead, east, advance in ops:
        now += advance
        fix = at(tid, now + ahead, east, 0.0)
        before = gate.targets.get(tid)
        try:
            events = gate.admit(fix, now, REF)
        except FixRejectedError:
            after = gate.targets.get(tid)
            if before is not None and after is not None:  # a refusal moves nothing
                assert (after.last_fix_t_s, after.n_accepted) == (
                    before.last_fix_t_s,
                    before.n_accepted,
                )
            continue
        new = [e for e in events if e.kind is EventKind.NEW and e.target_id == tid]
        if new and new[0].first_fix is not None:
            assert new[0].first_fix.t_s < fix.t_s
        if not new:
            assert fix.t_s > newest[tid]
        newest[tid] = fix.t_s
        assert gate.targets[tid].state is TargetState.ACTIVE
        gate.tick(now)
        for gone in [k for k in newest if k not in gate.targets]:
            del newest[gone]


# -------------------------------------------------------------------- log rate limit


def test_rejection_warnings_are_one_line_per_reason_per_interval(
    caplog: pytest.LogCaptureFixture,
) -> None:
    now = [0.0]
    logger = logging.getLogger("test.ratelimit")
    warnings = RateLimitedLog(logger, 10.0, lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="test.ratelimit"):
        for k in range(100_000):  # 100 s of rejections at 1 kHz, two reasons
            now[0] = k * 1e-3
            warnings.warn("nan" if k % 2 else "schema", f"message {k}")
        now[0] = 200.0
        warnings.flush()
    # per reason: the first line of each 10 s interval and one summary of the rest
    assert warnings.lines == len(caplog.records) <= 2 * (2 * 10 + 1)
    summaries = [r.getMessage() for r in caplog.records if "more [nan]" in r.getMessage()]
    first_lines = [r for r in caplog.records if r.getMessage().startswith("message")]
    counted = sum(int(s.split()[0]) for s in summaries)
    nan_first = sum(1 for r in first_lines if int(r.getMessage().split()[1]) % 2)
    assert counted + nan_first == 50_000  # every rejection is in some line's count


# ------------------------------------------------------------------ status, bounded


def test_dropped_and_conflicting_targets_leave_the_status_and_strings_are_cut() -> None:
    from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
    from gcs_tracker.service.app.fix_intake import FixIntake
    from gcs_tracker.service.app.service_config import ServiceConfig
    from gcs_tracker.service.app.state import ServiceState
    from gcs_tracker.service.app.status import MAX_TEXT_CHARS, status_document

    state = ServiceState(ServiceConfig(status_forget_s=10.0))
    intake = FixIntake(MemoryFixSource(), FixGate(GateConfig(allow=("*",))), lambda f: None)
    book = state.targets
    for tid, st_name in (("gone", "dropped"), ("spoofed", "conflict"), ("here", "active")):
        book.last_fix_t_s[tid] = T0
        book.state[tid] = st_name  # type: ignore[assignment]
        book.reasons[tid] = "x" * 10_000
    book.changed_t_s.update(gone=T0, spoofed=T0 + 5.0)
    doc = status_document(state, intake, T0 + 9.0)
    assert [t["id"] for t in doc["targets"]] == ["gone", "here", "spoofed"]
    assert all(len(t["reason"]) <= MAX_TEXT_CHARS for t in doc["targets"])
    assert doc["conflict"] == {"spoofed": doc["targets"][2]["reason"]}
    doc = status_document(state, intake, T0 + 11.0)  # "gone" was dropped 11 s ago
    assert [t["id"] for t in doc["targets"]] == ["here", "spoofed"]
    book.forget_before(T0 + 16.0 - 10.0)  # what the status task does: memory, too
    assert set(book.last_fix_t_s) == set(book.state) == {"here"}
