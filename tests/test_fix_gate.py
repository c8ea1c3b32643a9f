"""The fix gate with staleness interleaved: ordering holds through stale and dropped.

An independent model of :class:`FixGate` is driven by the same random interleaving of
fixes (any target, any GPS time around the receiver clock), clock advances and
``tick()`` calls; every decision, reason and event must agree, and no target ever
accepts a fix that is not newer than every fix it accepted before, whether it was
active, stale, or dropped and come back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.errors import FixRejectedError
from gcs_tracker.service.domain.fix_gate import EventKind, FixGate, GateConfig, TargetState
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.domain.target_conflict import ConflictConfig

T0 = 1_700_000_000.0
# drop_after_s > max_age_s + future_tolerance_s: a fix old enough to predate a dropped
# target's newest is refused as from_past, so ordering holds across a drop too
# every id trusted and conflict detection off: this pins ordering and staleness alone
CONFIG = GateConfig(
    allow=("*",),
    stale_after_s=2.0,
    drop_after_s=12.0,
    max_age_s=8.0,
    future_tolerance_s=2.0,
    conflict=ConflictConfig(n_evidence=1_000_000),
)

# one operation:
#   ("fix", target, k): GPS time now + k / 2 s (fresh, late, or from the future);
#   ("refix", target, k): GPS time of the newest fix this target ever had + k / 2 s
#       (a duplicate, a reordered or a next fix: the ordering edge, stale or not);
#   ("wait", s, tick): the receiver clock moves on (across stale_after_s and
#       drop_after_s), then staleness is applied or not (the intake ticks every 0.5 s);
#   ("tick",): staleness is applied.
fix_op = st.tuples(st.just("fix"), st.sampled_from("ab"), st.integers(-10, 5))
refix_op = st.tuples(st.just("refix"), st.sampled_from("ab"), st.integers(-3, 2))
wait_op = st.tuples(st.just("wait"), st.sampled_from([0.25, 1.0, 2.5, 4.0, 13.0]), st.booleans())
tick_op = st.tuples(st.just("tick"))


@dataclass
class ModelTarget:
    newest_t_s: float
    last_arrival_s: float
    stale: bool = False


@dataclass
class GateModel:
    """What the gate must do, written from its specification (module docstring)."""

    cfg: GateConfig
    known: dict[str, ModelTarget] = field(default_factory=dict)

    def admit(self, tid: str, t_s: float, now_s: float) -> tuple[str | None, list[EventKind]]:
        """(rejection reason or None, events)."""
        if t_s - now_s > self.cfg.future_tolerance_s:
            return "from_future", []
        if now_s - t_s > self.cfg.max_age_s:
            return "from_past", []
        rec = self.known.get(tid)
        if rec is None:
            self.known[tid] = ModelTarget(t_s, now_s)
            return None, [EventKind.NEW]
        if t_s == rec.newest_t_s:
            return "duplicate", []
        if t_s < rec.newest_t_s:
            return "out_of_order", []
        events = [EventKind.RECOVERED] if rec.stale else []
        self.known[tid] = ModelTarget(t_s, now_s)
        return None, events

    def tick(self, now_s: float) -> list[tuple[str, EventKind]]:
        events = []
        for tid in sorted(self.known):
            rec = self.known[tid]
            silent_s = now_s - rec.last_arrival_s
            if silent_s >= self.cfg.drop_after_s:
                if not rec.stale:
                    events.append((tid, EventKind.STALE))
                events.append((tid, EventKind.DROPPED))
                del self.known[tid]
            elif silent_s >= self.cfg.stale_after_s and not rec.stale:
                rec.stale = True
                events.append((tid, EventKind.STALE))
        return events


@given(st.lists(st.one_of(fix_op, refix_op, wait_op, tick_op), min_size=1, max_size=60))
@settings(max_examples=500, deadline=None)
def test_ordering_holds_under_staleness_and_drops(ops: list[tuple[Any, ...]]) -> None:
    gate = FixGate(CONFIG)
    model = GateModel(CONFIG)
    now_s = T0
    ever_newest: dict[str, float] = {}  # per target, across drops
    for op in ops:
        if op[0] in ("wait", "tick"):
            if op[0] == "wait":
                now_s += op[1]
            if op[0] == "tick" or op[2]:
                events = gate.tick(now_s)
                assert [(e.target_id, e.kind) for e in events] == model.tick(now_s)
            continue
        kind, tid, k = op
        t_s = (ever_newest.get(tid, now_s) if kind == "refix" else now_s) + 0.5 * k
        state_before = gate.targets.get(tid)
        reason, expected = model.admit(tid, t_s, now_s)
        try:
            events = gate.admit(TargetFix(tid, t_s, 47.0, 8.0), now_s)
        except FixRejectedError as exc:
            assert exc.reason == reason, (tid, t_s, now_s, state_before)
            continue
        assert reason is None, f"{tid} accepted t={t_s - T0} ({state_before}); model: {reason}"
        assert [e.kind for e in events] == expected
        # the property itself: whatever state the target was in (active, stale, or
        # dropped and back), an accepted fix is newer than every one it had accepted
        assert t_s > ever_newest.get(tid, -float("inf")), (tid, t_s - T0, state_before)
        ever_newest[tid] = t_s
    assert {k: r.state is TargetState.STALE for k, r in gate.targets.items()} == {
        k: r.stale for k, r in model.known.items()
    }
