"""One flag vocabulary: every command's options come from the table, with help and defaults."""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from functools import partial

import pytest

from gcs_tracker import bench
from gcs_tracker.cli import SUBCOMMANDS, subcommand_parser
from gcs_tracker.flags import (
    FLAGS,
    SETTINGS_FLAGS,
    Default,
    add_flags,
    geodetic_point,
    parser,
    setting_overrides,
)
from gcs_tracker.tools import embedded_broker, latency_bench

#: every parser of the project: the subcommands and the tools run as their own programs
PARSERS: dict[str, Callable[[], argparse.ArgumentParser]] = {
    **{name: partial(subcommand_parser, name) for name in SUBCOMMANDS},
    "bench --service": latency_bench.build_parser,
    "bench --sim": bench.build_sim_parser,
    "embedded-broker": embedded_broker.build_parser,
}
UNITS = ("-m", "-s", "-ms", "-deg", "-hz", "-m-s")
DIMENSIONLESS = {"--speed", "--buffer"}  # a clock ratio, a fraction of the half-frame


def _options(p: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in p._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]


def _long(action: argparse.Action) -> str:
    return next(o for o in action.option_strings if o.startswith("--") and o in FLAGS)


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_every_option_comes_from_the_table_with_a_help_line(name: str) -> None:
    options = _options(PARSERS[name]())
    assert options
    for action in options:
        long = [o for o in action.option_strings if o.startswith("--") and o in FLAGS]
        assert long, f"{name}: {action.option_strings} is not in FLAGS"
        f = FLAGS[long[0]]
        assert action.dest == f.dest, f"{name}: {f.name}"
        if f.action is None:
            assert (action.type, action.choices, action.nargs) == (f.type, f.choices, f.nargs)
        if action.help is not argparse.SUPPRESS:
            assert action.help and action.help.startswith(f.help.replace("%", "%%")), f.name
            assert len(f.help) > 8, f"{f.name} has no real help line"


def _help_chunks(text: str) -> dict[str, str]:
    """``--help`` text cut into one chunk per option, keyed by its long name."""
    chunks: dict[str, str] = {}
    current = None
    for line in text.splitlines():
        m = re.match(r"  (?:-\w, )?(--[\w-]+)", line)
        if m:
            current = m.group(1)
            chunks[current] = ""
        if current is not None:
            chunks[current] += " " + line.strip()
    return chunks


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_help_shows_every_default(name: str) -> None:
    p = PARSERS[name]()
    chunks = _help_chunks(p.format_help())
    for action in _options(p):
        if action.help is argparse.SUPPRESS:
            assert _long(action) not in chunks  # a tool's own protocol stays out of --help
            continue
        chunk = chunks[_long(action)]
        if isinstance(action, argparse._StoreTrueAction) or action.required:
            assert "(default:" not in chunk, chunk  # a switch is off, a required flag has none
            continue
        assert "(default: " in chunk, f"{name}: {chunk}"
        shown = chunk.split("(default: ", 1)[1]
        if isinstance(action.default, list) and action.default:
            assert shown.startswith(" ".join(map(str, action.default))), chunk
        elif action.default not in (None, []):
            assert shown.startswith(str(action.default)), chunk
        else:
            assert not shown.startswith(("None", ")")), chunk  # says what unset means


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_help_of_every_subcommand_runs_from_the_command_line(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs_tracker.cli import main

    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: {subcommand_parser(name).prog} ") and "options:" in out


def test_the_table_has_no_flag_nobody_takes() -> None:
    used = {o for build in PARSERS.values() for a in _options(build()) for o in a.option_strings}
    assert set(FLAGS) - used == set()


def test_units_are_in_the_names() -> None:
    for f in FLAGS.values():
        if f.type is float and f.name not in DIMENSIONLESS:
            assert f.name.endswith(UNITS), f"{f.name}: a number with a unit carries it"
    for f in FLAGS.values():
        if f.setting is not None and f.setting.endswith(("_m", "_s", "_deg", "_hz")):
            assert f.name.endswith(UNITS), f"{f.name} sets {f.setting}: name the unit as it does"


@pytest.mark.parametrize(
    ("command", "old"),
    [
        ("run", ["--max-duration", "5"]),
        ("run", ["--clock-anchor", "5"]),
        ("check-config", ["--mqtt-url", "mqtt://x"]),
        ("check-config", ["--no-rejection-x"]),
        ("simulate", ["--duration", "5"]),
        ("simulate", ["--z-max", "100"]),
        ("simulate", ["--fov", "60"]),
        ("simulate", ["--traces", "real"]),
        ("simulate", ["--gps-rate", "2"]),
        ("simulate", ["--wind-east", "2"]),
        ("simulate", ["--gust", "2"]),
        ("replay", ["--rate-hz", "2"]),
        ("replay", ["--noise-m", "2"]),
        ("replay", ["--start-delay", "2"]),
        ("replay", ["--truth", "t.jsonl"]),
        ("score", ["--vehicle", "v", "--targets", "t"]),
        ("demo", ["--duration", "5"]),
        ("study", ["rejection", "--duration", "5"]),
    ],
)
def test_old_names_and_abbreviations_are_refused(command: str, old: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        subcommand_parser(command).parse_args(old)
    assert exc.value.code == 2


def test_old_latency_bench_names_are_refused() -> None:
    for old in (["--targets", "5"], ["--rate", "20"], ["--duration", "3"], ["--n", "3"]):
        with pytest.raises(SystemExit):
            latency_bench.build_parser().parse_args(old)


def test_run_and_check_config_take_the_same_settings_flags() -> None:
    from gcs_tracker.config.settings import settings_from_args

    names = {name: {o for a in _options(subcommand_parser(name)) for o in a.option_strings}
             for name in ("run", "check-config")}  # fmt: skip
    for name in names.values():
        assert set(SETTINGS_FLAGS) <= name
    argv = ["--z-max-m", "150", "--fov-deg", "60", "--fov-v-deg", "50", "--no-rejection",
            "--origin", "47.1,8.2,400", "--camera", "fixed", "--particles", "50"]  # fmt: skip
    loaded = [
        settings_from_args(subcommand_parser(name).parse_args(argv))
        for name in ("run", "check-config")
    ]
    assert loaded[0] == loaded[1]
    s = loaded[0]
    assert (s.altitude.z_max_m, s.camera.fov_h_deg, s.camera.fov_v_deg) == (150.0, 60.0, 50.0)
    assert (s.rejection.enabled, s.camera.mount, s.estimator.n_particles) == (False, "fixed", 50)
    assert (s.origin.mode, s.origin.lat_deg, s.origin.lon_deg, s.origin.alt_m) == (
        "fixed", 47.1, 8.2, 400.0)  # fmt: skip


def test_setting_overrides_only_for_given_flags_in_table_order_and_set_last() -> None:
    p = parser("x", "x")
    names = ["--set", "--fov-h-deg", "--z-max-m", "--fov-deg", "--camera", "--rejection",
             "--origin"]  # fmt: skip
    add_flags(p, names)
    argv = ["--set", "camera.mount=fixed", "--fov-h-deg", "80", "--fov-deg", "60",
            "--no-rejection", "--origin", "1.5,2.5"]  # fmt: skip
    assert setting_overrides(p.parse_args(argv), names) == [
        "origin.mode=fixed",
        "origin.lat_deg=1.5",
        "origin.lon_deg=2.5",
        "camera.fov_h_deg=60.0",
        "camera.fov_v_deg=60.0",
        "camera.fov_h_deg=80.0",  # the per-axis flag after --fov-deg: it wins
        "rejection.enabled=false",
        "camera.mount=fixed",  # --set last: it wins over every named flag
    ]
    assert setting_overrides(p.parse_args([]), names) == []
    assert setting_overrides(p.parse_args(["--rejection"]), names) == ["rejection.enabled=true"]
    # a flag the caller did not name overrides nothing, even when parsed
    assert setting_overrides(p.parse_args(["--z-max-m", "90"]), ["--camera"]) == []


def test_set_wins_over_a_named_flag_and_a_named_flag_over_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from gcs_tracker.config.settings import settings_from_args

    monkeypatch.setenv("GCS_TRACKER_MAVLINK__LINK", "udpout:10.0.0.1:14550")
    monkeypatch.setenv("GCS_TRACKER_ALTITUDE__Z_MAX_M", "180")
    p = subcommand_parser("run")
    s = settings_from_args(p.parse_args(["--link", "udpin:0.0.0.0:14551", "--fov-h-deg", "80",
                                         "--set", "camera.fov_h_deg=85"]))  # fmt: skip
    assert (s.mavlink.link, s.camera.fov_h_deg, s.altitude.z_max_m) == (
        "udpin:0.0.0.0:14551", 85.0, 180.0)  # fmt: skip


def test_settings_backed_help_shows_the_configured_value(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GCS_TRACKER_ALTITUDE__Z_MAX_M", "150")
    chunks = _help_chunks(subcommand_parser("check-config").format_help())
    assert "(default: 150.0, from the configuration's altitude.z_max_m)" in chunks["--z-max-m"]
    assert "(default: 70.0, from the configuration's camera.fov_v_deg)" in chunks["--fov-v-deg"]
    # an invalid environment does not break --help: it names the setting instead
    monkeypatch.setenv("GCS_TRACKER_ALTITUDE__Z_MAX_M", "high")
    chunks = _help_chunks(subcommand_parser("run").format_help())
    assert "(default: the configuration's altitude.z_max_m)" in chunks["--z-max-m"]


def test_a_command_default_of_its_own_and_what_help_says_for_it() -> None:
    p = parser("x", "x")
    add_flags(
        p, ["--duration-s", "--mqtt"], {"--duration-s": 120.0, "--mqtt": Default(None, "ours")}
    )
    assert p.parse_args([]).duration_s == 120.0
    assert p.parse_args([]).mqtt is None
    chunks = _help_chunks(p.format_help())
    assert "(default: 120.0)" in chunks["--duration-s"]
    assert "(default: ours)" in chunks["--mqtt"]
    with pytest.raises(KeyError):
        add_flags(parser("y", "y"), ["--seed"], {"--duration-s": 1.0})
    with pytest.raises(KeyError):
        add_flags(parser("z", "z"), ["--no-such-flag"])


@pytest.mark.parametrize("text", ["1,2,3,4", "47", "a,b", "nan,8", "47,8,inf", ""])
def test_a_malformed_origin_is_refused_by_the_parser(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError):
        geodetic_point(text)
    with pytest.raises(SystemExit):
        subcommand_parser("run").parse_args(["--origin", text])


def test_an_out_of_range_origin_is_a_configuration_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from gcs_tracker.config import check_config

    assert check_config.main(["--origin", "95,8"]) == 2
    assert "origin.lat_deg" in capsys.readouterr().err
