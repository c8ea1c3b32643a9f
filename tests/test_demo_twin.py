"""The offline twin of a demo: where its scored stretch starts, and the stretch itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs_tracker.errors import InputError
from gcs_tracker.sim.scenarios import make_scenario
from gcs_tracker.tools.demo_twin import from_tau, live_start


def _write(path: Path, rows: list[dict[str, object]]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _vehicle(t_s: float, mode: str, armed: bool, setpoints: int, alt_m: float) -> dict[str, object]:
    return {"t_unix_s": t_s, "mode": mode, "armed": armed, "setpoints_rx": setpoints,
            "east_m": 1.5, "north_m": -2.0, "alt_m": alt_m}  # fmt: skip


def test_the_stretch_starts_at_the_first_sample_in_attitude_control(tmp_path: Path) -> None:
    _write(tmp_path / "targets.jsonl", [{"t_s": 1000.0, "id": "t0"}, {"t_s": 1000.0, "id": "t1"}])
    _write(tmp_path / "vehicle.jsonl", [
        _vehicle(990.0, "STABILIZE", False, 0, 0.0),
        _vehicle(1001.0, "GUIDED", True, 0, 0.0),  # ArduCopter: GUIDED before its take-off
        _vehicle(1009.0, "AUTO.TAKEOFF", True, 3, 25.0),
        _vehicle(1012.5, "OFFBOARD", True, 40, 30.2),
        _vehicle(1013.0, "OFFBOARD", True, 45, 30.4),
    ])  # fmt: skip
    start = live_start(tmp_path)
    assert start.tau0_s == pytest.approx(12.5)
    assert (start.east_m, start.north_m, start.alt_m) == (1.5, -2.0, 30.2)
    _write(tmp_path / "vehicle.jsonl", [_vehicle(1001.0, "GUIDED", True, 0, 0.0)])
    with pytest.raises(InputError, match="attitude control"):
        live_start(tmp_path)


def test_from_tau_restarts_the_scenario_time_there() -> None:
    sc = make_scenario("walk", np.random.default_rng(4), duration_s=30.0, dt_s=0.1)
    part = from_tau(sc, 12.8)
    assert part.t_s[0] == 0.0 and part.duration_s == pytest.approx(30.0 - 12.8)
    np.testing.assert_allclose(part.sample(5.0), sc.sample(17.8), atol=1e-9)
    np.testing.assert_array_equal(part.speed_m_s[:, 0], sc.speed_m_s[:, 128])


def test_a_twin_flown_alone_is_the_one_flown_with_the_others() -> None:
    """Each twin's particles are seeded afresh: picking one changes nothing of it."""
    from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings
    from gcs_tracker.tools.demo_twin import TWINS, LiveStart, offline_twins

    params = load_settings(DEFAULT_CONFIG, ["estimator.n_particles=30"]).to_tracker_params()
    start = LiveStart(tau0_s=6.0, east_m=3.0, north_m=-2.0, alt_m=25.0)
    every = offline_twins(params, "walk", 3, False, 20.0, start, 12.0)
    alone = offline_twins(params, "walk", 3, False, 20.0, start, 12.0, names=("live_start",))
    assert sorted(every) == sorted(TWINS) and list(alone) == ["live_start"]
    assert alone["live_start"].metrics == every["live_start"].metrics
    assert every["live_start"].metrics != every["stretch"].metrics  # the start state counts
    with pytest.raises(InputError, match="unknown offline twin"):
        offline_twins(params, "walk", 3, False, 20.0, start, 12.0, names=("live",))
