"""Scenarios: perturbations checked against a closed form on a straight recording, their
statistics, reproducibility, the rogue, fixes and batching."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.errors import TraceError
from gcs_tracker.sim import traces as traces_mod
from gcs_tracker.sim.scenarios import (
    Perturbation,
    make_scenario,
    make_scenarios,
    recordings,
    recordings_scan,
    stack_scenarios,
)
from gcs_tracker.sim.trace_cleaning import wrap_pi
from gcs_tracker.sim.traces import TRACES_ENV, Trace, trace_from_positions

V_M_S = 2.0


def straight_north(duration_s: float = 2000.0) -> Trace:
    t = np.arange(duration_s + 1.0)
    pos = np.stack([np.zeros_like(t), V_M_S * t], -1)
    return trace_from_positions("walk", "straight", t, pos)


STRAIGHT = straight_north()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rogue=st.booleans(), n_targets=st.integers(1, 7))
def test_property_closed_form_on_straight_recording(seed: int, rogue: bool, n_targets: int) -> None:
    """Target i at tau: (0, 2a) + 2 s_i (tau + d_i) (sin h_i, cos h_i) + o_i."""
    sc = make_scenario(
        "walk",
        np.random.default_rng(seed),
        duration_s=120.0,
        rogue=rogue,
        traces=[STRAIGHT],
        n_targets=n_targets,
    )
    assert (sc.rogue is not None) == rogue
    a = sc.recording_start_s
    for i in range(sc.n_targets):
        s, d, h, o = sc.speed_scale[i], sc.start_shift_s[i], sc.heading_rad[i], sc.start_offset_m[i]
        expect = (
            np.array([0.0, V_M_S * a])
            + V_M_S * s * (sc.t_s[:, None] + d) * np.array([math.sin(h), math.cos(h)])
            + o
        )
        assert np.allclose(sc.pos_m[i], expect, atol=1e-6)
        assert np.allclose(sc.speed_m_s[i], V_M_S * s)
        assert np.allclose(wrap_pi(sc.cog_rad[i] - h), 0.0, atol=1e-9)
    assert sc.t_s.shape == (121,) and sc.pos_m.shape == (n_targets, 121, 2)


def test_perturbation_statistics_measured_from_positions() -> None:
    """Heading, speed and offsets recovered from the motion, over 1000 targets."""
    base = straight_north()
    scs = make_scenarios("walk", 200, seed=3, duration_s=60.0, traces=[base])
    disp = np.concatenate([sc.pos_m[:, -1] - sc.pos_m[:, 0] for sc in scs])  # (1000, 2)
    heading = np.arctan2(disp[:, 0], disp[:, 1])
    speed_scale = np.hypot(disp[:, 0], disp[:, 1]) / (60.0 * V_M_S)
    assert np.std(heading) == pytest.approx(math.radians(5.0), rel=0.1)
    assert abs(np.mean(heading)) < math.radians(0.5)
    assert np.mean(speed_scale) == pytest.approx(1.0, abs=0.006)
    assert np.std(speed_scale) == pytest.approx(0.05, rel=0.1)
    shifts = np.concatenate([sc.start_shift_s for sc in scs])
    assert shifts.min() >= 0.0 and shifts.max() <= 5.0
    assert np.mean(shifts) == pytest.approx(2.5, abs=0.15)
    # start location: east offset of the start point (the north one mixes in the shift)
    start_east = np.concatenate([sc.pos_m[:, 0, 0] for sc in scs])
    assert np.std(start_east) == pytest.approx(5.0, rel=0.1)


def test_reproducible_and_run_independent_of_batch_size() -> None:
    a = make_scenarios("bike", 4, seed=11, source="synthetic", duration_s=100.0)
    b = make_scenarios("bike", 4, seed=11, source="synthetic", duration_s=100.0)
    c = make_scenarios("bike", 2, seed=11, source="synthetic", duration_s=100.0)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.pos_m, y.pos_m) and x.source == y.source
    assert np.array_equal(a[1].pos_m, c[1].pos_m)
    assert not np.allclose(a[0].pos_m, a[1].pos_m)
    d = make_scenarios("bike", 1, seed=12, source="synthetic", duration_s=100.0)
    assert not np.allclose(a[0].pos_m, d[0].pos_m)


def test_rogue_heading_and_divergence() -> None:
    scs = make_scenarios("walk", 20, seed=5, rogue=True, source="synthetic", duration_s=300.0)
    ratios = []
    for sc in scs:
        assert sc.rogue is not None
        turn = abs(math.degrees(wrap_pi(sc.heading_rad[sc.rogue])))
        assert 150.0 <= turn <= 180.0
        others = np.delete(sc.pos_m, sc.rogue, axis=0)  # (4, n, 2)
        centre = others.mean(axis=0)
        rogue_d = np.hypot(*(sc.pos_m[sc.rogue] - centre).T)
        others_d = np.hypot(*(others - centre).transpose(2, 0, 1))
        ratios.append(rogue_d.max() / others_d.max())
    assert np.median(ratios) > 5.0
    plain = make_scenarios("walk", 3, seed=5, rogue=False, source="synthetic", duration_s=60.0)
    assert all(sc.rogue is None for sc in plain)


def test_rogue_on_straight_recording_goes_the_other_way() -> None:
    sc = make_scenario(
        "walk", np.random.default_rng(2), duration_s=100.0, rogue=True, traces=[straight_north()]
    )
    assert sc.rogue is not None
    v = sc.pos_m[sc.rogue, -1] - sc.pos_m[sc.rogue, 0]
    assert v[1] < -0.85 * V_M_S * 100 * sc.speed_scale[sc.rogue]  # heading south


def test_sample_and_fixes() -> None:
    sc = make_scenario("car", np.random.default_rng(4), duration_s=50.0)
    assert np.allclose(sc.sample(10.0), sc.pos_m[:, 10])
    assert np.allclose(sc.sample([10.5]), 0.5 * (sc.pos_m[:, 10:11] + sc.pos_m[:, 11:12]))
    fx = sc.fixes(rate_hz=2.0, latency_s=0.3)
    assert fx.t_fix_s.shape == (101,) and fx.pos_m.shape == (5, 101, 2)
    assert np.allclose(fx.t_rx_s - fx.t_fix_s, 0.3)
    assert np.allclose(fx.pos_m[:, ::2], sc.pos_m)
    noisy = sc.fixes(rate_hz=1.0, noise_m=4.0, rng=np.random.default_rng(0))
    assert np.std(noisy.pos_m - sc.pos_m) == pytest.approx(4.0, rel=0.1)
    with pytest.raises(ValueError, match="Generator"):
        sc.fixes(noise_m=1.0)


def test_stack_scenarios() -> None:
    scs = make_scenarios("car", 3, seed=1, rogue=True, source="synthetic", duration_s=30.0)
    batch = stack_scenarios(scs)
    assert batch.pos_m.shape == (3, 5, 31, 2) and batch.cog_rad.shape == (3, 5, 31)
    assert list(batch.rogue) == [sc.rogue for sc in scs]
    assert np.array_equal(batch.pos_m[2], scs[2].pos_m)
    other = make_scenarios("car", 1, seed=1, source="synthetic", duration_s=40.0)
    with pytest.raises(ValueError):
        stack_scenarios([scs[0], other[0]])


def test_real_recordings() -> None:
    scs = make_scenarios("car", 4, seed=2, source="real", duration_s=300.0)
    assert all(not sc.source.startswith("synthetic") for sc in scs)
    for sc in scs:
        assert np.all(sc.speed_m_s < 50.0) and np.all(np.isfinite(sc.pos_m))


def test_no_long_enough_recording_is_a_clear_error() -> None:
    with pytest.raises(TraceError, match="no walk recording"):
        make_scenario("walk", np.random.default_rng(0), 5000.0, traces=[straight_north(100.0)])
    with pytest.raises(TraceError):
        make_scenario("boat", np.random.default_rng(0))


def test_custom_perturbation_zero_gives_identical_targets() -> None:
    zero = Perturbation(
        heading_std_rad=0.0, speed_scale_std=0.0, start_shift_max_s=0.0, offset_std_m=0.0
    )
    sc = make_scenario("bike", np.random.default_rng(9), 60.0, perturbation=zero)
    assert np.allclose(sc.pos_m, sc.pos_m[:1])


def test_recordings_name_their_files_and_real_never_falls_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.delenv(TRACES_ENV, raising=False)
    traces, scan = recordings_scan("bike", "real")
    assert scan is not None and traces == scan.traces and traces
    assert {le.entry.path.split("/")[0] for le in scan.loaded} == {
        "python-fitparse",
        "tormoder-fit",
    }
    assert recordings_scan("bike", "synthetic") == (None, None)
    with pytest.raises(ValueError, match="source must be"):
        recordings_scan("bike", "maybe")
    monkeypatch.setattr(traces_mod, "VENDORED_DIR", tmp_path / "no-data")
    with pytest.raises(TraceError, match="no real bike trace found"):
        recordings_scan("bike", "real")
    with pytest.raises(TraceError, match="no real bike trace found"):
        make_scenarios("bike", 1, seed=1, source="real")
    with caplog.at_level(logging.WARNING, logger="gcs_tracker.sim.scenarios"):
        assert recordings("bike", "auto") is None  # "auto" only: synthetic, with a warning
    assert "using synthetic bike tracks instead" in caplog.text


@pytest.mark.parametrize("kind", ["walk", "bike", "car"])
def test_a_tail_extends_the_scenario_without_changing_it(kind: str) -> None:
    for traces in (None, recordings(kind, "real")):
        for seed in range(2):
            plain = make_scenario(kind, np.random.default_rng(seed), duration_s=90.0,
                                  rogue=True, traces=traces)  # fmt: skip
            long = make_scenario(kind, np.random.default_rng(seed), duration_s=90.0,
                                 rogue=True, traces=traces, tail_s=150.0)  # fmt: skip
            n = plain.t_s.size
            assert long.t_s[-1] == 240.0 and long.source == plain.source
            np.testing.assert_array_equal(long.pos_m[:, :n], plain.pos_m)
            np.testing.assert_array_equal(long.speed_m_s[:, :n], plain.speed_m_s)
            np.testing.assert_array_equal(long.cog_rad[:, :n], plain.cog_rad)
            # the tail moves on at the recording's pace (no jump, no standstill)
            step_m = np.linalg.norm(np.diff(long.pos_m[:, n - 1 :], axis=1), axis=-1)
            assert step_m.max() < 3.0 * max(float(long.speed_m_s.max()), 1.0)
            assert step_m.sum() > 0.0


def test_a_tail_past_the_recording_stands_at_its_end() -> None:
    short = straight_north(120.0)
    sc = make_scenario("walk", np.random.default_rng(3), duration_s=100.0, traces=[short],
                       perturbation=Perturbation(0.0, 0.0, 0.0, 0.0), tail_s=60.0)  # fmt: skip
    end = np.array([0.0, V_M_S * 120.0])
    np.testing.assert_allclose(sc.pos_m[:, -1], np.broadcast_to(end, (5, 2)))
    assert np.all(sc.speed_m_s[:, -1] == 0.0)
    assert np.all(sc.speed_m_s[:, 0] == V_M_S)
    with pytest.raises(ValueError, match="tail_s"):
        make_scenario("walk", np.random.default_rng(3), traces=[STRAIGHT], tail_s=-1.0)
