"""compose.yaml and the Dockerfile, without a Docker engine.

With Debian's ``docker-compose`` installed, ``docker-compose config`` validates the file
against the Compose schema and resolves it (anchors, defaults); otherwise the YAML is
parsed as is. Either way the services' commands are run through the very argument
parsers and settings loader of the programs they start, so a flag the programs do not
know, a bad link address or an invalid setting fails here, not in a container.
"""

from __future__ import annotations

import shutil
import subprocess
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SERVICES = {"mosquitto", "sim-vehicle", "tracker", "replay"}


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
    assert set(services) == SERVICES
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
    assert lines[0] == "FROM python:3.11-slim"
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert any(ln.startswith("RUN pip install .") for ln in lines)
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
