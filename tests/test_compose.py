"""compose.yaml and the Dockerfile, without a Docker engine.

With Debian's ``docker-compose`` installed, ``docker-compose config`` validates the file
against the Compose schema and resolves it (anchors, defaults); otherwise the YAML is
parsed as is. Either way the services' commands are run through the very argument
parsers and settings loader of the programs they start, so a flag the programs do not
know, a bad link address or an invalid setting fails here, not in a container.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from gcs_tracker.config.run import CONFIG_ERROR_EXIT, MAVSDK_MISSING
from gcs_tracker.tools import healthcheck

ROOT = Path(__file__).resolve().parents[1]
SERVICES = {"mosquitto", "sim-vehicle", "tracker", "replay"}
VEHICLE_SERVICES = {"tracker-udp", "tracker-serial"}  # profiles: only when named


def _resolved_compose() -> dict[str, Any]:
    binary = shutil.which("docker-compose")
    if binary is None:
        data = yaml.safe_load((ROOT / "compose.yaml").read_text())
    else:
        proc = subprocess.run(
            [binary, "-f", str(ROOT / "compose.yaml"), "config"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, f"docker-compose config failed:\n{proc.stderr}"
        data = yaml.safe_load(proc.stdout)
    assert isinstance(data, dict)
    return data


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return _resolved_compose()


def _argv(service: dict[str, Any]) -> list[str]:
    command = service["command"]
    assert isinstance(command, list), "commands are exec-form lists (no shell)"
    return [str(a) for a in command]


def test_services_and_broker(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert set(services) == SERVICES | VEHICLE_SERVICES
    broker = services["mosquitto"]
    assert str(broker["image"]).startswith("eclipse-mosquitto:2")
    assert _argv(broker) == ["mosquitto", "-c", "/mosquitto/config/gcs-tracker.conf"]
    mounted = {str(v).split(":")[1]: str(v).split(":")[0] for v in broker["volumes"]}
    conf = (ROOT / mounted["/mosquitto/config/gcs-tracker.conf"]).read_text().splitlines()
    for line in ("listener 1883", "allow_anonymous false", "set_tcp_nodelay true",
                 "password_file /mosquitto/config/passwd",
                 "acl_file /mosquitto/config/gcs-tracker.acl"):  # fmt: skip
        assert line in conf
    assert "allow_anonymous true" not in conf
    # the ACL mounted is the shipped one, the one the demo and the tests run with
    from gcs_tracker.tools.broker_auth import ACL

    assert (ROOT / mounted["/mosquitto/config/gcs-tracker.acl"]).read_text() == ACL
    # the password file is generated into secrets/ (ignored by git and by docker build)
    assert Path(mounted["/mosquitto/config/passwd"]).resolve() == ROOT / "secrets/mqtt/passwd"
    assert "secrets/" in (ROOT / ".gitignore").read_text().split()
    assert "secrets" in (ROOT / ".dockerignore").read_text().split()
    # published on the host's loopback only
    ports = [str(p) for p in broker["ports"]]
    assert ports and all(p.startswith("127.0.0.1:1883:1883") for p in ports), ports
    for name in ("sim-vehicle", "tracker", "replay"):
        assert services[name]["image"] == "gcs-tracker:latest"
        assert "build" in services[name]
        assert any(str(v).startswith("data:/data") for v in services[name]["volumes"])


def test_sim_vehicle_command_parses_and_listens_for_the_tracker(compose: dict[str, Any]) -> None:
    from sim_vehicle.cli import build_parser

    svc = compose["services"]["sim-vehicle"]
    assert svc["entrypoint"] == ["sim-vehicle"]
    args = build_parser().parse_args(_argv(svc))
    assert args.link == "udpin:0.0.0.0:14550"
    assert args.log.startswith("/data/")
    # its take-off altitude (MIS_TAKEOFF_ALT) is the tracker's start altitude
    from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings

    assert args.takeoff_alt == load_settings(DEFAULT_CONFIG).altitude.start_alt_m


def test_tracker_command_loads_valid_settings(compose: dict[str, Any], tmp_path: Path) -> None:
    from gcs_tracker.config import run
    from gcs_tracker.config.settings import settings_from_args

    svc = compose["services"]["tracker"]
    argv = _argv(svc)
    args = run.build_parser().parse_args(argv)
    assert args.config == Path("/app/config/default.toml")
    args.config = ROOT / "config" / "default.toml"  # the same file, as copied into /app
    assert args.mqtt_username == "tracker"
    mounts = {str(v).split(":")[1]: str(v).split(":")[0] for v in svc["volumes"]}
    assert Path(mounts[str(args.mqtt_password_file)]).name == "tracker.password"
    args.mqtt_password_file = tmp_path / "tracker.password"  # the generated file's stand-in
    args.mqtt_password_file.write_text("generated\n")
    settings = settings_from_args(args)
    assert settings.mqtt.username == "tracker"
    assert settings.mqtt.security().password == "generated"
    run.service_config(settings, None)  # rates consistent with the MPC
    assert settings.mavlink.link == "udpout:sim-vehicle:14550"
    assert settings.mqtt.host_port() == ("mosquitto", 1883)
    assert settings.origin.mode == "home"  # the simulated vehicle's home is the origin
    from gcs_tracker.service.domain.link_address import UdpAddress, parse_link_address

    address = parse_link_address(settings.mavlink.link)
    assert address == UdpAddress(listen=False, host="sim-vehicle", port=14550)
    depends = svc["depends_on"]
    assert depends["mosquitto"]["condition"] == "service_healthy"


def test_replay_command_parses(compose: dict[str, Any]) -> None:
    from gcs_tracker.cli import SUBCOMMANDS
    from gcs_tracker.tools import replay

    argv = _argv(compose["services"]["replay"])
    assert argv[0] == "replay" and argv[0] in SUBCOMMANDS
    args = replay.build_parser().parse_args(argv[1:])
    assert replay.parse_mqtt_url(args.mqtt) == ("mosquitto", 1883)
    assert args.mqtt_username == "replay"
    mounts = {
        str(v).split(":")[1]: str(v).split(":")[0] for v in compose["services"]["replay"]["volumes"]
    }
    assert Path(mounts[str(args.mqtt_password_file)]).name == "replay.password"
    assert str(args.targets_log).startswith("/data/")
    assert args.start_delay_s > 0  # let the vehicle take off first


def test_dockerfile_is_slim_non_root_and_installs_the_package() -> None:
    text = (ROOT / "Dockerfile").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim-bookworm"
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    # both backends, at the locked versions, and the MAVSDK library must load in the image
    installs = [ln for ln in lines if ln.startswith("RUN pip install")]
    assert installs == [
        'RUN pip install --constraint constraints.txt ".[mavsdk]" && rm -rf build *.egg-info \\'
    ]
    assert any("import gcs_tracker.service.adapters.mavsdk.link" in ln for ln in lines)
    assert any(ln.startswith("COPY") and "constraints.txt" in ln for ln in lines)
    # the entrypoints compose uses are the package's console scripts
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert {"gcs-tracker", "sim-vehicle"} <= set(scripts)
    assert 'ENTRYPOINT ["gcs-tracker"]' in lines
    # everything pip needs is copied in; the venv and outputs are not
    for what in ("pyproject.toml", "gcs_tracker", "sim_vehicle", "config"):
        assert any(ln.startswith("COPY") and what in ln for ln in lines), what
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert {".venv", ".git", "out"} <= set(ignored)
    # the shipped GPS traces go in too, and the installed package is told where they are
    assert any(ln.startswith("COPY data") for ln in lines) and "data" not in ignored
    env = [ln.split(None, 1)[1] for ln in lines if ln.startswith("ENV ")]
    assert any("GCS_TRACKER_TRACES=/app/data/traces" in e for e in env)


# ------------------------------------------------------------- healthchecks, a real vehicle

LOG_FLAGS = {"tracker": "--status-log", "sim-vehicle": "--log", "replay": "--targets-log"}


def _health_argv(service: dict[str, Any]) -> list[str]:
    test = [str(a) for a in service["healthcheck"]["test"]]
    assert test[0] in ("CMD", "CMD-SHELL")
    return test[1:]


@pytest.mark.parametrize("name", sorted(SERVICES | VEHICLE_SERVICES))
def test_every_service_has_a_healthcheck_on_its_own_output(
    compose: dict[str, Any], name: str
) -> None:
    service = compose["services"][name]
    health = service["healthcheck"]
    assert {"test", "interval", "timeout", "retries"} <= set(health)
    if name == "mosquitto":
        return  # checked above: it accepts the tracker's credentials
    argv = _health_argv(service)
    assert argv[:3] == ["python", "-m", "gcs_tracker.tools.healthcheck"]
    args = healthcheck.build_parser().parse_args(argv[3:])
    command = _argv(service)
    flag = LOG_FLAGS[name.split("-")[0] if name.startswith("tracker") else name]
    assert str(args.file) == command[command.index(flag) + 1]  # the file it keeps writing
    assert args.max_age_s >= 2.0  # the tracker's status period is 0.5 s, the truth log's 1 s
    assert "start_period" in health  # the vehicle takes off / the replay waits first


def test_a_plain_up_opens_no_mavlink_port_and_no_device(compose: dict[str, Any]) -> None:
    services = compose["services"]
    for name in SERVICES:
        svc = services[name]
        assert "profiles" not in svc, name
        assert "devices" not in svc and svc.get("network_mode") != "host", name
        if name != "mosquitto":
            assert "ports" not in svc, name
    for name in VEHICLE_SERVICES:
        assert services[name]["profiles"] == [name.replace("tracker-", "vehicle-")]


def _vehicle_settings(argv: list[str], tmp_path: Path) -> Any:
    from gcs_tracker.config import run
    from gcs_tracker.config.settings import settings_from_args

    args = run.build_parser().parse_args(argv)
    args.config = ROOT / "config" / "default.toml"
    args.mqtt_password_file = tmp_path / "tracker.password"
    args.mqtt_password_file.write_text("generated\n")
    settings = settings_from_args(args)
    run.service_config(settings, None)
    assert settings.mqtt.host_port() == ("mosquitto", 1883)
    assert settings.origin.mode == "home"  # a real vehicle's home is the origin
    return settings


def test_the_udp_vehicle_profile_listens_on_the_published_port(
    compose: dict[str, Any], tmp_path: Path
) -> None:
    from gcs_tracker.service.domain.link_address import UdpAddress, parse_link_address

    svc = compose["services"]["tracker-udp"]
    settings = _vehicle_settings(_argv(svc), tmp_path)
    address = parse_link_address(settings.mavlink.link)
    assert address == UdpAddress(listen=True, host="0.0.0.0", port=14540)
    published = [str(p) for p in svc["ports"]]
    assert published == ["127.0.0.1:14540:14540/udp"]  # loopback only: the router's


def test_the_serial_vehicle_profile_passes_in_the_device_it_opens(
    compose: dict[str, Any], tmp_path: Path
) -> None:
    svc = compose["services"]["tracker-serial"]
    argv = _argv(svc)
    device, baud = argv[argv.index("--link") + 1].rsplit(":", 1)
    assert [str(d) for d in svc["devices"]] == [f"{device}:{device}"]
    assert int(baud) == 921600 and svc["group_add"] == ["dialout"]
    settings = _vehicle_settings(argv, tmp_path)
    assert settings.mavlink.link == f"{device}:{baud}"
    from gcs_tracker.service.domain.link_address import SerialAddress, parse_link_address

    assert parse_link_address(settings.mavlink.link) == SerialAddress(device, int(baud))


def test_the_healthcheck_tells_fresh_json_lines_from_stale_broken_or_missing(
    tmp_path: Path,
) -> None:
    log = tmp_path / "status.jsonl"
    now = 1_700_000_000.0
    assert "not written yet" in str(healthcheck.check(log, 5.0, now))
    log.write_text('{"version": 1}\n{"version": 1, "t_s": 2}\n{"half": ')
    os.utime(log, (now - 1.0, now - 1.0))
    assert healthcheck.check(log, 5.0, now) is None  # the last complete line is an object
    os.utime(log, (now - 6.0, now - 6.0))
    assert "6.0 s ago" in str(healthcheck.check(log, 5.0, now))
    log.write_text("[1, 2]\n")
    os.utime(log, (now, now))
    assert "not an object" in str(healthcheck.check(log, 5.0, now))
    log.write_text("Traceback (most recent call last):\n")
    os.utime(log, (now, now))
    assert "not JSON" in str(healthcheck.check(log, 5.0, now))
    log.write_text('{"no newline yet": 1}')
    os.utime(log, (now, now))
    assert "no complete line" in str(healthcheck.check(log, 5.0, now))


def test_the_healthcheck_command_exits_by_health(tmp_path: Path) -> None:
    log = tmp_path / "vehicle.jsonl"
    cmd = [sys.executable, "-m", "gcs_tracker.tools.healthcheck", str(log), "--max-age-s", "60"]
    missing = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 1 and missing.stdout.startswith("unhealthy: ")
    log.write_text('{"t_s": 0.1}\n')
    fresh = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert fresh.returncode == 0 and fresh.stdout.startswith("healthy: ")


# ------------------------------------------------------------------ locked dependencies


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, version = line.split("==")
            pins[canonicalize_name(name)] = version
    return pins


def test_constraints_pin_every_dependency_the_image_installs_within_pyproject() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = [Requirement(r) for r in project["dependencies"]]
    wanted += [Requirement(r) for r in project["optional-dependencies"]["mavsdk"]]
    pins = _pins()
    for req in wanted:
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is not in constraints.txt: run scripts/lock.sh"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"constraints.txt pins {req.name}=={pins[name]}, outside {req.specifier}: "
            "run scripts/lock.sh"
        )
    assert "gcs-tracker" not in pins  # the project itself is built from the source


def test_a_missing_mavsdk_extra_is_a_clear_error_not_a_traceback(tmp_path: Path) -> None:
    """``import mavsdk`` fails as it does where the extra is not installed (None in
    sys.modules makes the import system raise ModuleNotFoundError for it)."""
    code = (
        "import sys; sys.modules['mavsdk'] = None\n"
        "from gcs_tracker.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    argv = ["--backend", "mavsdk", "--link", "udpin:127.0.0.1:14599", "--max-duration-s", "1"]
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == CONFIG_ERROR_EXIT, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == f"gcs-tracker: {MAVSDK_MISSING}"
