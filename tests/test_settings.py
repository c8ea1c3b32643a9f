"""Settings: the default file, precedence (file < env < CLI), conversions, clear errors."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.config import check_config
from gcs_tracker.config.settings import DEFAULT_CONFIG, Settings, load_settings, parse_overrides
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in list(os.environ):
        if key.upper().startswith("GCS_TRACKER_"):
            monkeypatch.delenv(key)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_default_file_is_the_shipped_config_and_loads() -> None:
    assert DEFAULT_CONFIG == REPO / "config" / "default.toml"
    s = load_settings()
    assert s.config_file == DEFAULT_CONFIG
    assert (s.camera.mount, s.camera.fov_h_deg, s.altitude.z_max_m) == ("gimbaled", 70.0, 200.0)
    assert (s.rates.control_hz, s.rates.setpoint_hz, s.rates.heartbeat_hz) == (10.0, 50.0, 1.0)
    assert s.rates.status_hz == 2.0
    assert s.mavlink.backend == "pymavlink" and s.origin.mode == "first_fix"


def test_default_file_matches_built_in_defaults() -> None:
    from_file = load_settings().model_dump(exclude={"config_file", "seed"})
    built_in = load_settings(None).model_dump(exclude={"config_file", "seed"})
    assert from_file == built_in


def test_every_shipped_config_is_valid() -> None:
    files = sorted((REPO / "config").glob("*.toml"))
    assert DEFAULT_CONFIG in files
    for path in files:
        load_settings(path)


def test_tracker_params_are_table_3_1_in_radians() -> None:
    p = load_settings().to_tracker_params()
    assert p == TrackerParams()  # the core's defaults are Table 3.1 too
    assert p.vehicle.tilt_max_rad == pytest.approx(45.0 * math.pi / 180.0)
    assert p.vehicle.rate_max_rad_s == pytest.approx(math.pi / 2)
    assert p.vehicle.c_d_per_s == pytest.approx(9.80665 * 1.0 / 22.0)
    assert p.camera.fov_h_rad == pytest.approx(70.0 * math.pi / 180.0)
    assert p.horizon.n_steps == 50


def test_fixed_camera_and_other_sections_map_through(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        [camera]
        mount = "fixed"
        fov_h_deg = 90
        fov_v_deg = 60
        buffer = 0.2
        [altitude]
        z_max_m = 1000
        [rejection]
        enabled = false
        [mpc]
        mode = "qp"
        [weights]
        q_cam = 0.01
        """,
    )
    p = load_settings(path).to_tracker_params()
    assert not p.camera.gimbaled
    assert (p.camera.fov_h_rad, p.camera.fov_v_rad) == pytest.approx((math.pi / 2, math.pi / 3))
    assert p.camera.buffer == 0.2 and p.altitude.z_max_m == 1000.0
    assert not p.rejection.enabled and p.mpc_mode == "qp" and p.weights.q_cam == 0.01


def test_env_overrides_file_and_cli_overrides_env(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write(tmp_path, "[camera]\nfov_h_deg = 50\nfov_v_deg = 55\n")
    monkeypatch.setenv("GCS_TRACKER_CAMERA__FOV_H_DEG", "60")
    monkeypatch.setenv("gcs_tracker_altitude__z_max_m", "300")  # case-insensitive
    monkeypatch.setenv("GCS_TRACKER_MQTT__URL", "mqtt://broker.example:8883")
    s = load_settings(path)
    assert (s.camera.fov_h_deg, s.camera.fov_v_deg, s.altitude.z_max_m) == (60.0, 55.0, 300.0)
    assert s.to_mqtt_config().hostname == "broker.example" and s.to_mqtt_config().port == 8883
    s = load_settings(path, ["camera.fov_h_deg=65", "seed=7"])
    assert (s.camera.fov_h_deg, s.seed) == (65.0, 7)


def test_env_can_name_the_config_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path, "[camera]\nmount = 'fixed'\n")
    monkeypatch.setenv("GCS_TRACKER_CONFIG_FILE", str(path))
    assert load_settings(None).camera.mount == "fixed"


def test_password_only_from_env_and_never_printed(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("GCS_TRACKER_MQTT__PASSWORD", "hunter2")
    monkeypatch.setenv("GCS_TRACKER_MQTT__USERNAME", "tracker")
    s = load_settings()
    assert s.to_mqtt_config().security.password == "hunter2"
    assert "hunter2" not in repr(s.to_mqtt_config()) + repr(s) + str(s.model_dump())
    assert check_config.main([str(DEFAULT_CONFIG)]) == 0
    assert check_config.main([str(DEFAULT_CONFIG), "--json"]) == 0
    assert "hunter2" not in capsys.readouterr().out


def test_gate_and_mqtt_configs() -> None:
    s = load_settings(None, ["targets.stale_after_s=3", "mqtt.owntracks_enabled=false"])
    assert s.to_gate_config().stale_after_s == 3.0
    assert s.to_mqtt_config().topics == ("gcs-tracker/targets/+/fix",)
    assert load_settings(None).to_mqtt_config().topics[1] == "owntracks/+/+"


def test_fixed_origin(tmp_path: Path) -> None:
    s = load_settings(None, ["origin.mode=fixed", "origin.lat_deg=47.5", "origin.lon_deg=8.25"])
    origin = s.origin.to_geo_origin()
    assert origin is not None and (origin.lat_deg, origin.lon_deg) == (47.5, 8.25)
    assert load_settings(None).origin.to_geo_origin() is None


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (["camera.fov_h_deg=200"], "camera.fov_h_deg: Input should be less than 180 (got '200')"),
        (["camera.fov_v_deg=wide"], "camera.fov_v_deg: Input should be a valid number"),
        (["camera.mount=tilted"], "camera.mount: Input should be 'gimbaled' or 'fixed'"),
        (["camera.buffer=1"], "camera.buffer: Input should be less than 1"),
        (["camera.fvo_h_deg=60"], "camera.fvo_h_deg: Extra inputs are not permitted"),
        (["horizon.dt_s=0.3"], "horizon_s / dt_s must be an integer"),
        (["altitude.z_min_m=300"], "z_min_m (300.0) must be below z_max_m (200.0)"),
        (["altitude.start_alt_m=5"], "start_alt_m (5.0) must lie in [z_min_m, z_max_m]"),
        (["rates.setpoint_hz=100"], "rates.setpoint_hz: Input should be less than or equal to 50"),
        (["rates.control_hz=30", "rates.setpoint_hz=25"], "must be at least control_hz"),
        (["targets.drop_after_s=1"], "drop_after_s (1.0) must exceed stale_after_s (5.0)"),
        (["targets.max_age_s=70"], "must exceed max_age_s + future_tolerance_s (70.0 + 0.5)"),
        (["mqtt.url=http://broker"], "url 'http://broker' must look like mqtt://HOST[:PORT]"),
        (["mqtt.url=mqtt://broker:99999"], "mqtt: url 'mqtt://broker:99999'"),
        (["mqtt.status_topic=a/#"], "must be a concrete topic"),
        (["mavlink.backend=dronekit"], "mavlink.backend: Input should be 'pymavlink' or 'mavsdk'"),
        (["origin.mode=fixed"], "mode 'fixed' needs both lat_deg and lon_deg"),
        (["vehicle.tilt_max_deg=nan"], "vehicle.tilt_max_deg"),
        (
            ["estimator.window_n=1"],
            "estimator.window_n: Input should be greater than or equal to 2",
        ),
    ],
)
def test_bad_values_give_clear_errors(overrides: list[str], expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings(None, overrides)
    assert expected in str(info.value)


def test_all_errors_reported_together(tmp_path: Path) -> None:
    path = write(tmp_path, "colour = 1\n[cmaera]\nx = 1\n[camera]\nfov_h_deg = -5\n")
    with pytest.raises(ConfigError) as info:
        load_settings(path)
    text = str(info.value)
    assert str(path) in text
    for part in ("colour: Extra inputs", "cmaera: Extra inputs", "camera.fov_h_deg: Input should"):
        assert part in text


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_settings(write(tmp_path, "[camera\nmount = 1"))


def test_parse_overrides() -> None:
    assert parse_overrides(["a.b=1", "a.c = x=y", "d=2"]) == {"a": {"b": "1", "c": "x=y"}, "d": "2"}
    for bad in (["novalue"], ["a..b=1"], ["=3"]):
        with pytest.raises(ConfigError, match=r"section\.key=value"):
            parse_overrides(bad)
    with pytest.raises(ConfigError, match="conflicts"):
        parse_overrides(["a=1", "a.b=2"])


def test_check_config_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert check_config.main([str(DEFAULT_CONFIG), "--json", "--set", "camera.mount=fixed"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"]["camera"]["mount"] == "fixed"
    assert out["tracker_params"]["camera"]["gimbaled"] is False
    assert out["tracker_params"]["vehicle"]["c_d_per_s"] == pytest.approx(9.80665 / 22.0)
    assert check_config.main([str(DEFAULT_CONFIG)]) == 0
    assert "configuration OK" in capsys.readouterr().out
    bad = write(tmp_path, "[camera]\nfov_h_deg = 400\n")
    assert check_config.main([str(bad)]) == 2  # as run exits for it
    err = capsys.readouterr().err
    assert err.startswith("error: invalid settings") and "camera.fov_h_deg" in err


@given(
    fov_h=st.floats(1.0, 179.0),
    fov_v=st.floats(1.0, 179.0),
    tilt=st.floats(1.0, 89.0),
    mount=st.sampled_from(["gimbaled", "fixed"]),
)
@settings(max_examples=50, deadline=None)
def test_degrees_become_radians(fov_h: float, fov_v: float, tilt: float, mount: str) -> None:
    s = Settings(
        camera={"mount": mount, "fov_h_deg": fov_h, "fov_v_deg": fov_v},  # type: ignore[arg-type]
        vehicle={"tilt_max_deg": tilt},  # type: ignore[arg-type]
    )
    p = s.to_tracker_params()
    assert p.camera.fov_h_rad == pytest.approx(fov_h / 180.0 * math.pi, rel=1e-12)
    assert p.camera.fov_v_rad == pytest.approx(fov_v / 180.0 * math.pi, rel=1e-12)
    assert p.vehicle.tilt_max_rad == pytest.approx(tilt / 180.0 * math.pi, rel=1e-12)
    assert p.camera.gimbaled == (mount == "gimbaled")


def test_named_flags_become_overrides_and_set_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    from gcs_tracker.config.settings import settings_from_args
    from gcs_tracker.flags import SETTINGS_FLAGS, add_flags, parser, setting_overrides

    p = parser("x", "x")
    add_flags(p, SETTINGS_FLAGS)
    monkeypatch.setenv("GCS_TRACKER_MAVLINK__LINK", "udpout:10.0.0.1:14550")
    args = p.parse_args(
        ["--camera", "fixed", "--link", "udpin:0.0.0.0:14551", "--no-rejection",
         "--fov-h-deg", "80", "--set", "camera.fov_h_deg=85", "--backend", "mavsdk"]
    )  # fmt: skip
    assert setting_overrides(args, SETTINGS_FLAGS)[-1] == "camera.fov_h_deg=85"
    s = settings_from_args(args)
    assert s.config_file == DEFAULT_CONFIG
    assert (s.camera.mount, s.camera.fov_h_deg, s.rejection.enabled) == ("fixed", 85.0, False)
    assert (s.mavlink.link, s.mavlink.backend) == ("udpin:0.0.0.0:14551", "mavsdk")  # flag > env
    assert settings_from_args(p.parse_args([])).mavlink.link == "udpout:10.0.0.1:14550"
    with pytest.raises(SystemExit):  # not one of the choices: argparse refuses it
        p.parse_args(["--camera", "sideways"])
    with pytest.raises(ConfigError, match=r"camera\.mount"):
        settings_from_args(p.parse_args(["--set", "camera.mount=sideways"]))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["targets.drop_after_s=20"], "must exceed max_age_s + future_tolerance_s"),
        (["targets.max_age_s=59.5"], "must exceed max_age_s + future_tolerance_s"),
        (["camera.fov_h_deg=500"], "camera.fov_h_deg"),
    ],
)
def test_check_config_and_run_refuse_the_same_configuration_with_2(
    overrides: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs_tracker.config import run

    argv = [arg for kv in overrides for arg in ("--set", kv)]
    assert check_config.main(argv) == 2
    assert message in capsys.readouterr().err
    assert run.main(argv) == 2
    assert message in capsys.readouterr().err
