"""Hover-thrust estimator against a vertical truth model simulated here, and frames' mapping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker import frames
from gcs_tracker.service.domain.hover_thrust import G_M_S2, HoverThrustConfig, HoverThrustEstimator

C_DZ_G = 0.06
THRUST_RATE = 2.0


def _fly(
    hover_true: float,
    est: HoverThrustEstimator,
    rng: np.random.Generator,
    duration_s: float,
    vel_noise_m_s: float = 0.02,
    telem_hz: float = 20.0,
    tilt_rad: float = 0.0,
    vel_every: int = 1,
    gust_m_s2: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Vertical flight (1 kHz Euler) under an altitude-holding thrust; (t, estimate) at telemetry.

    The controller maps its paper thrust T with the estimate (as the service does), so the
    closed loop is the service's; the truth uses ``hover_true`` (thrust-to-weight 1 / h).
    """
    dt = 1e-3
    n_sub = round(1.0 / (telem_hz * dt))
    z, v, thrust01 = 0.0, 0.0, est.estimate01
    cmd = est.estimate01
    ts, hs = [], []
    v_meas = 0.0
    gust = 0.0
    vertical = math.cos(tilt_rad) * math.cos(0.5 * tilt_rad)
    for k in range(round(duration_s / dt)):
        t = k * dt
        if k % (n_sub * vel_every) == 0:  # velocity may arrive less often than snapshots
            v_meas = v + vel_noise_m_s * rng.standard_normal()
        if k % 100 == 0:  # a vertical gust acceleration, held 0.1 s
            gust = gust_m_s2 * rng.standard_normal()
        if k % n_sub == 0:
            h = est.update(t, -v_meas, tilt_rad, 0.5 * tilt_rad, cmd)
            ts.append(t)
            hs.append(h)
            paper_t = -0.3 * z - 0.6 * v  # a PD altitude hold, no integral
            cmd = frames.paper_thrust_to_thrust01(paper_t, h) / vertical
        thrust01 += THRUST_RATE * (cmd - thrust01) * dt
        acc = G_M_S2 * thrust01 / hover_true * vertical - G_M_S2 - C_DZ_G * G_M_S2 * v + gust
        v += acc * dt
        z += v * dt
    return np.asarray(ts), np.asarray(hs)


@pytest.mark.parametrize("hover_true", [0.3, 0.4, 0.6])
def test_converges_within_a_few_percent(hover_true: float) -> None:
    est = HoverThrustEstimator(HoverThrustConfig(initial01=0.5))
    t, h = _fly(hover_true, est, np.random.default_rng(1), duration_s=15.0)
    after = h[t > 8.0]
    assert np.all(np.abs(after - hover_true) < 0.03 * hover_true), (after.min(), after.max())
    assert est.counters["updates"] > 100
    assert est.counters["gated"] == 0


def test_converges_while_tilted() -> None:
    est = HoverThrustEstimator(HoverThrustConfig(initial01=0.5))
    _, h = _fly(0.4, est, np.random.default_rng(2), duration_s=15.0, tilt_rad=0.3)
    assert abs(h[-1] - 0.4) < 0.012


@pytest.mark.parametrize(("telem_hz", "vel_every"), [(10.0, 1), (50.0, 1), (50.0, 5)])
def test_telemetry_rate_and_held_velocity(telem_hz: float, vel_every: int) -> None:
    est = HoverThrustEstimator()
    t, h = _fly(0.45, est, np.random.default_rng(6), 12.0, telem_hz=telem_hz, vel_every=vel_every)
    assert np.all(np.abs(h[t > 8.0] - 0.45) < 0.01)


def test_gusts_and_noise_stay_close() -> None:
    est = HoverThrustEstimator()
    t, h = _fly(0.4, est, np.random.default_rng(7), 30.0, vel_noise_m_s=0.05, gust_m_s2=1.0)
    assert np.all(np.abs(h[t > 10.0] - 0.4) < 0.03 * 0.4), (h[t > 10.0].min(), h[t > 10.0].max())


def test_rate_limit_and_slow() -> None:
    cfg = HoverThrustConfig(initial01=0.5, max_rate_per_s=0.05)
    est = HoverThrustEstimator(cfg)
    t, h = _fly(0.3, est, np.random.default_rng(3), duration_s=6.0)
    steps = np.diff(h) / np.diff(t)
    assert np.all(np.abs(steps) <= 0.05 + 1e-9)
    assert h[t < 1.0].min() > 0.5 - 0.05  # not faster than the limit allows
    assert est.counters["rate_limited"] > 0


def test_starts_at_the_configured_value_and_rejects_bad_config() -> None:
    assert HoverThrustEstimator(HoverThrustConfig(initial01=0.37)).estimate01 == 0.37
    with pytest.raises(ValueError, match="initial01"):
        HoverThrustConfig(initial01=0.95)
    with pytest.raises(ValueError, match="bounds"):
        HoverThrustConfig(min01=0.05)
    with pytest.raises(ValueError, match="lpf_tau_s"):
        HoverThrustConfig(lpf_tau_s=float("nan"))


def test_nan_ignored_and_counted_without_corrupting() -> None:
    rng = np.random.default_rng(4)
    # the same flight with NaNs interleaved: a NaN sample between two good ones is skipped
    dt, v = 0.05, 0.0
    est_a, est_b = HoverThrustEstimator(), HoverThrustEstimator()
    for k in range(200):
        v = 0.3 * math.sin(0.5 * k * dt) + 0.01 * rng.standard_normal()
        est_a.update(k * dt, v, 0.0, 0.0, 0.45)
        est_b.update(k * dt, v, 0.0, 0.0, 0.45)
        est_b.update(k * dt + 0.01, float("nan"), 0.0, 0.0, 0.45)
        est_b.update(k * dt + 0.02, v, float("inf"), 0.0, 0.45)
    assert est_b.counters["non_finite"] == 400
    assert est_b.estimate01 == est_a.estimate01
    assert est_a.counters["updates"] > 100


def test_out_of_order_and_gap() -> None:
    est = HoverThrustEstimator()
    est.update(1.0, 0.0, 0.0, 0.0, 0.5)
    est.update(0.5, 0.0, 0.0, 0.0, 0.5)
    est.update(1.0, 0.0, 0.0, 0.0, 0.5)
    est.update(5.0, 10.0, 0.0, 0.0, 0.5)  # a 4 s gap: no 2.5 m/s^2 from it
    assert est.counters["out_of_order"] == 2
    assert est.counters["gaps"] == 1
    assert est.estimate01 == 0.5


def test_free_fall_and_tilt_give_no_measurement() -> None:
    est = HoverThrustEstimator()
    for k in range(100):  # falling at g with zero thrust: the ratio is undefined
        est.update(0.02 * k, G_M_S2 * 0.02 * k, 0.0, 0.0, 0.0)
    assert est.counters["ill_conditioned"] > 0 and est.counters["updates"] == 0
    est2 = HoverThrustEstimator()
    for k in range(100):
        est2.update(0.02 * k, 0.0, 1.2, 0.0, 0.5)
    assert est2.counters["tilted"] > 0 and est2.counters["updates"] == 0
    assert est.estimate01 == est2.estimate01 == 0.5


finite_or_not = st.one_of(st.floats(-1e6, 1e6), st.sampled_from([math.nan, math.inf, -math.inf]))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0.0, 0.3), finite_or_not, finite_or_not, finite_or_not, finite_or_not),
        min_size=1,
        max_size=200,
    ),
    st.floats(0.1, 0.9),
)
def test_garbage_stays_bounded(
    samples: list[tuple[float, float, float, float, float]], initial: float
) -> None:
    est = HoverThrustEstimator(HoverThrustConfig(initial01=initial))
    t = 0.0
    for dt, vd, roll, pitch, thrust in samples:
        t += dt
        h = est.update(t, vd, roll, pitch, thrust)
        assert 0.1 <= h <= 0.9 and math.isfinite(h)
        assert abs(h - initial) <= 0.05 * t + 1e-9  # the rate limit, from the start
    assert est.counters["samples"] == len(samples)


@settings(max_examples=100, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(0.1, 0.9))
def test_thrust_mapping(thrust: float, hover01: float) -> None:
    t01 = frames.paper_thrust_to_thrust01(thrust, hover01)
    assert t01 == pytest.approx(min(max(hover01 * (1.0 + thrust), 0.0), 1.0), abs=1e-12)
    if hover01 * (1.0 + thrust) <= 1.0:
        assert frames.thrust01_to_paper_thrust(t01, hover01) == pytest.approx(thrust, abs=1e-9)
    # 0.5 is the old mapping exactly, and T = 0 hovers
    assert (
        frames.paper_thrust_to_thrust01(thrust)
        == frames.paper_to_mavlink_attitude(0.0, 0.0, thrust)[2]
    )
    assert frames.paper_thrust_to_thrust01(0.0, hover01) == pytest.approx(hover01)
    roll, pitch, t2 = frames.paper_to_mavlink_attitude_hover(0.1, 0.2, thrust, hover01)
    assert (roll, pitch, t2) == (0.1, -0.2, t01)


def test_thrust_mapping_rejects_bad_hover() -> None:
    for bad in (0.0, 0.95, math.nan):
        with pytest.raises(ValueError, match="hover01"):
            frames.paper_thrust_to_thrust01(0.0, bad)


def test_settings_reach_the_service_config() -> None:
    from gcs_tracker.config import run
    from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings
    from gcs_tracker.errors import ConfigError

    default = run.service_config(load_settings(DEFAULT_CONFIG), None)
    assert default.hover_thrust01 == 0.5
    assert default.hover_estimator is not None and default.hover_estimator.initial01 == 0.5
    assert default.hover_estimator.thrust_rate_per_s == 2.0  # the vehicle's tau_T
    set_04 = load_settings(DEFAULT_CONFIG, ["vehicle.hover_thrust01=0.4"])
    cfg = run.service_config(set_04, None)
    assert cfg.hover_thrust01 == 0.4 and cfg.hover_estimator.initial01 == 0.4
    off = load_settings(DEFAULT_CONFIG, ["vehicle.estimate_hover_thrust=false"])
    assert run.service_config(off, None).hover_estimator is None
    with pytest.raises(ConfigError, match=r"vehicle\.hover_thrust01"):
        load_settings(DEFAULT_CONFIG, ["vehicle.hover_thrust01=0.95"])


def test_service_config_checks_the_hover_thrust() -> None:
    from gcs_tracker.service.app.service_config import ServiceConfig

    with pytest.raises(ValueError, match="hover_thrust01"):
        ServiceConfig(hover_thrust01=0.05)
    with pytest.raises(ValueError, match="initial01"):
        ServiceConfig(hover_thrust01=0.4, hover_estimator=HoverThrustConfig(initial01=0.5))
