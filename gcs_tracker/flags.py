"""One flag vocabulary for every command of gcs-tracker.

Every command-line option of ``gcs-tracker`` (``run``, ``demo``, ``simulate``, ``study``,
``replay``, ``score``, ``check-config``, ``bench``, ``bench --service``, ``fuzz``) and of the
embedded broker is declared once, in :data:`FLAGS`: its name (with the unit in it where
the value has one, as in the settings keys: ``--z-max-m``, ``--fov-deg``,
``--duration-s``), its type, its help line and, for an option that sets a configuration
value, the dotted settings key. A command picks its flags with :func:`add_flags` and may
give one a default of its own (the demo runs 120 s), never another name, type or meaning.
``--help`` shows every default: a value, what unset means (``now``), or the value the
configuration gives (``200.0 from the configuration (altitude.z_max_m)``).

A settings-backed option defaults to ``None`` in the commands that load the settings,
so that an absent flag leaves the file and the environment in charge;
:func:`setting_overrides` turns the given ones into ``section.key=value`` overrides,
which win over both, with ``--set`` last. :data:`SETTINGS_FLAGS` are the options of every
command that loads the settings (``run`` and ``check-config``).
It imports nothing of gcs_tracker but its errors (the offline commands use it alone).
"""

from __future__ import annotations

import argparse
import functools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "FLAGS",
    "MQTT_SECURITY_FLAGS",
    "SETTINGS_FLAGS",
    "Default",
    "Flag",
    "add_flags",
    "parser",
    "setting_overrides",
]

#: ``{"altitude.z_max_m": 200.0, ...}``: the configured values, for ``--help`` only
ConfiguredValues = Callable[[], Mapping[str, object]]


def geodetic_point(text: str) -> str:
    """``LAT,LON[,ALT]`` (degrees, metres): the text, checked for shape; else an error."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON[,ALT] in degrees") from None
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON[,ALT] in degrees")
    return text


def _origin_overrides(text: str) -> list[str]:
    lat, lon, *alt = text.split(",")
    out = ["origin.mode=fixed", f"origin.lat_deg={lat}", f"origin.lon_deg={lon}"]
    return out + [f"origin.alt_m={a}" for a in alt]


def _fov_overrides(value: float) -> list[str]:
    return [f"camera.fov_h_deg={value}", f"camera.fov_v_deg={value}"]


@dataclass(frozen=True)
class Flag:
    """One command-line option.

    Attributes
    ----------
    name : str
        ``--long-name``, with the unit in it where the value has one.
    help : str
        One line saying what the value is; ``--help`` appends the default.
    type : callable or None
        Converter of the text (None for switches).
    default : object
        The default of a command that gives none of its own.
    shown : str or None
        What ``--help`` says for a default of ``None`` (``"now"``, ``"no limit"``).
    choices : tuple of str or None
    metavar : str or None
    action : str or None
        ``"store_true"``, ``"append"``, ``"boolean"`` (``--x/--no-x``) or None (store).
    setting : str or None
        Dotted settings key (``altitude.z_max_m``) the option sets in the commands that
        load the settings.
    to_settings : callable or None
        The overrides of a value that sets more than ``setting`` (``--fov-deg``: both
        image axes; ``--origin``: the origin's mode and point).
    short : str or None
        A one-letter alias (``-v``).
    nargs : str or None
        ``"+"`` for a list.
    """

    name: str
    help: str
    type: Callable[[str], Any] | None = str
    default: Any = None
    shown: str | None = None
    choices: tuple[str, ...] | None = None
    metavar: str | None = None
    action: str | None = None
    setting: str | None = None
    to_settings: Callable[[Any], list[str]] | None = None
    short: str | None = None
    nargs: str | None = None

    @property
    def dest(self) -> str:
        return self.name.removeprefix("--").replace("-", "_")


@dataclass(frozen=True)
class Default:
    """A command's own default with the words ``--help`` shows for it."""

    value: Any
    shown: str


def _table(*flags: Flag) -> dict[str, Flag]:
    table: dict[str, Flag] = {}
    dests: set[str] = set()
    for f in flags:
        if not f.name.startswith("--") or f.name in table or f.dest in dests:
            raise ValueError(f"bad or repeated flag {f.name!r}")
        table[f.name] = f
        dests.add(f.dest)
    return table


def _switch(name: str, text: str, short: str | None = None) -> Flag:
    return Flag(name, text, None, action="store_true", short=short)


def _setting(name: str, text: str, type_: Callable[[str], Any] | None, key: str, **kw: Any) -> Flag:
    return Flag(name, text, type_, setting=key, **kw)


FILE, DIR, URL = "FILE", "DIR", "URL"
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
FOV_AXIS = "full field of view across the image {} axis (wins over --fov-deg)"

FLAGS: Mapping[str, Flag] = _table(
    # ------------------------------------------------------------ configuration
    Flag("--config", "TOML configuration file", Path, metavar=FILE, shown="config/default.toml"),
    Flag("--set", "override one setting (repeatable); wins over the file, environment and flags",
         action="append", default=(), metavar="SECTION.KEY=VALUE"),
    _setting("--log-level", "log level", str, "log_level", choices=LOG_LEVELS),
    # ------------------------------------------------------------ the vehicle link
    _setting("--link", "vehicle link, as pymavlink writes it: udpin:HOST:PORT (or udp:) "
             "listens, udpout:HOST:PORT sends to a vehicle, tcp:HOST:PORT connects, "
             "tcpin:HOST:PORT listens, /dev/ttyX[:BAUD] is a serial port",
             str, "mavlink.link", metavar=URL),
    _setting("--backend", "MAVLink library", str, "mavlink.backend",
             choices=("pymavlink", "mavsdk")),
    Flag("--autopilot", "firmware the simulated vehicle flies as (sim-vehicle --autopilot)",
         choices=("px4", "ardupilot"), default="px4"),
    _setting("--on-exit", "what the vehicle is left doing when the service stops", str,
             "mavlink.on_exit", choices=("hold", "land")),
    _setting("--setpoint-rate-hz", "SET_ATTITUDE_TARGET stream rate", float, "rates.setpoint_hz"),
    # ------------------------------------------------------------ broker and targets
    _setting("--mqtt", "MQTT broker, mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (TLS, port 8883)",
             str, "mqtt.url", metavar=URL),
    _setting("--mqtt-username", "MQTT username", str, "mqtt.username", metavar="NAME"),
    _setting("--mqtt-password-file", "file whose first line is the MQTT password (or env "
             "GCS_TRACKER_MQTT__PASSWORD)", Path, "mqtt.password_file", metavar=FILE),
    _setting("--mqtt-ca-file", "CA bundle (PEM) the mqtts:// broker is checked against (else "
             "the system's)", Path, "mqtt.ca_file", metavar=FILE),
    _setting("--mqtt-cert-file", "client certificate (PEM) for an mqtts:// broker", Path,
             "mqtt.cert_file", metavar=FILE),
    _setting("--mqtt-key-file", "the client certificate's private key (PEM)", Path,
             "mqtt.key_file", metavar=FILE),
    _setting("--origin", "fixed geodetic origin of the local plane (the vehicle's home)",
             geodetic_point, "origin.mode", metavar="LAT,LON[,ALT]", to_settings=_origin_overrides),
    Flag("--scenario", "kind of targets", choices=("walk", "bike", "car"), default="walk"),
    Flag("--source", "target tracks: real GPS traces (data/traces and $GCS_TRACKER_TRACES; an "
         "error if there is none), auto (real if any, else synthetic) or synthetic",
         choices=("auto", "real", "synthetic"), default="auto"),
    _switch("--rogue", "one target turned 150-180 deg away from the group"),
    Flag("--n-targets", "target counts, one run each", int, (5, 50), nargs="+", metavar="N"),
    Flag("--gps-rate-hz", "GPS fix rate", float, 1.0),
    Flag("--gps-noise-m", "GPS position noise per axis (1 sigma)", float, 0.0),
    Flag("--gps-latency-s", "GPS fix delivery latency", float, 0.0),
    # ------------------------------------------------------------ camera, altitude, control
    _setting("--camera", "camera mount", str, "camera.mount", choices=("gimbaled", "fixed")),
    _setting("--fov-deg", "full field of view, both image axes", float, "camera.fov_h_deg",
             to_settings=_fov_overrides),
    _setting("--fov-h-deg", FOV_AXIS.format("x"), float, "camera.fov_h_deg"),
    _setting("--fov-v-deg", FOV_AXIS.format("y"), float, "camera.fov_v_deg"),
    _setting("--buffer", "buffer zone: fraction of the half-frame kept free, [0, 1)", float,
             "camera.buffer"),
    _setting("--z-max-m", "altitude ceiling", float, "altitude.z_max_m"),
    _setting("--start-alt-m", "take-off altitude", float, "altitude.start_alt_m"),
    _setting("--mpc", "controller: qp (constrained MPC) or gain (the paper's)", str, "mpc.mode",
             choices=("gain", "qp")),
    _setting("--rejection", "target rejection (section 2.5)", None, "rejection.enabled",
             action="boolean"),
    _setting("--particles", "particles per target", int, "estimator.n_particles"),
    _setting("--seed", "random seed", int, "seed"),
    # ------------------------------------------------------------ time
    Flag("--duration-s", "session length: how long the targets move (scaled seconds)", float,
         300.0),
    Flag("--max-duration-s", "stop after this long tracking (scaled seconds)", float,
         shown="no limit"),
    Flag("--speed", "clock scale, the same for every peer (1: real time)", float, 1.0),
    Flag("--clock-anchor-s", "Unix time at which every peer's scaled clock agrees", float,
         shown="now"),
    Flag("--start-delay-s", "scaled time before the first fix", float, 0.0),
    Flag("--tail-s", "the targets go on this long after --duration-s (scaled s)", float, 0.0),
    Flag("--link-delay-ms", "one-way delay of the vehicle link, each way (scaled ms; 0: none)",
         float, 0.0),
    # ------------------------------------------------------------ wind (offline)
    Flag("--wind-east-m-s", "mean wind towards the east", float, 0.0),
    Flag("--wind-north-m-s", "mean wind towards the north", float, 0.0),
    Flag("--gust-sigma-m-s", "gust standard deviation, horizontal (half that vertically)", float,
         0.0),
    # ------------------------------------------------------------ studies and benchmarks
    Flag("--runs", "Monte-Carlo runs per configuration", int, 35),
    Flag("--workers", "local worker processes", int, shown="one per core"),
    Flag("--scheduler", "Dask scheduler address", metavar="tcp://HOST:PORT",
         shown="local processes"),
    Flag("--chunk", "runs simulated together per task", int, 35),
    _switch("--no-progress", "no progress bar"),
    _switch("--quick", "few repeats (a smoke test)"),
    _switch("--service", "benchmark the live service instead (bench --service --help)"),
    _switch("--sim", "time offline closed-loop sessions instead (bench --sim --help)"),
    Flag("--study-config", "index of the rejection study's configuration (0: gimbaled, no "
         "rejection)", int, 0, metavar="INDEX"),
    Flag("--worker", "where the tracker steps (the service: process)",
         choices=("process", "thread"), default="process"),
    # ------------------------------------------------------------ fuzzing
    Flag("--n-inputs", "generated inputs per fuzz target", int, 100_000),
    Flag("--target", "what to fuzz: the fix path, the tracker's or sim-vehicle's MAVLink "
         "receive path, or all three", choices=("fix", "mavlink-tracker", "mavlink-vehicle", "all"),
         default="all"),
    # ------------------------------------------------------------ files and output
    Flag("--out", "output directory", Path, metavar=DIR),
    Flag("--vehicle-log", "the vehicle's truth log, JSONL (sim-vehicle --log), or a .tlog",
         Path, metavar=FILE),
    Flag("--targets-log", "the targets' truth log, JSONL (replay writes it)", Path, metavar=FILE),
    Flag("--status-log", "the tracker's status log, JSONL (run appends to it)", Path,
         metavar=FILE),
    Flag("--tlog", "write every MAVLink message sent and received to this .tlog "
         "(pymavlink backend)", Path, metavar=FILE),
    Flag("--vehicle-link", "how the demo links sim-vehicle and the tracker: UDP, TCP, or "
         "serial over a pseudo-terminal pair", choices=("udp", "tcp", "serial"), default="udp"),
    Flag("--window", "samples scored: tracking (OFFBOARD and armed) or all (armed)",
         choices=("tracking", "all"), default="tracking"),
    _switch("--json", "print machine-readable JSON"),
    _switch("--verbose", "log every message", short="-v"),
    # ------------------------------------------------------------ the embedded broker
    Flag("--host", "address to listen on", default="127.0.0.1", metavar="HOST"),
    Flag("--port", "TCP port to listen on", int, 1883, metavar="PORT"),
    Flag("--password-dir", "folder of USER.password files: the only clients let in",
         Path, metavar=DIR),
    # ------------------------------------------------------------ the operator's page
    _setting("--ui", "serve the operator's live page ([ui]; loopback unless ui.host says "
             "otherwise, which needs a token)", None, "ui.enabled", action="boolean"),
    _setting("--ui-port", "TCP port of the operator's page (0: any free port)", int, "ui.port",
             metavar="PORT"),
    Flag("--follow-target-link", "where FOLLOW_TARGET goes: udpout:HOST:PORT (the tracker's "
         "follow_target.link)", default="udpout:127.0.0.1:14560", metavar=URL),
    Flag("--first-system-id", "MAVLink system of the first target (then +1 each; component 190)",
         int, 201),
    Flag("--targets-over", "the demo's targets send over MQTT (replay) or MAVLink FOLLOW_TARGET "
         "(follow-me)", choices=("mqtt", "mavlink"), default="mqtt"),
    # ------------------------------------------------------------ a tool's own subprocesses
    _switch("--publisher", "run as the latency bench's fix publisher"),
    Flag("--publish-log", "the publisher's log of publish times, JSONL", Path, metavar=FILE),
)  # fmt: skip

#: credentials and TLS: every command that talks to the broker takes them
MQTT_SECURITY_FLAGS: tuple[str, ...] = (
    "--mqtt-username",
    "--mqtt-password-file",
    "--mqtt-ca-file",
    "--mqtt-cert-file",
    "--mqtt-key-file",
)

#: the options of every command that loads the settings (run, check-config)
SETTINGS_FLAGS: tuple[str, ...] = (
    "--config",
    "--set",
    "--log-level",
    "--link",
    "--backend",
    "--on-exit",
    "--mqtt",
    *MQTT_SECURITY_FLAGS,
    "--origin",
    "--camera",
    "--fov-deg",
    "--fov-h-deg",
    "--fov-v-deg",
    "--buffer",
    "--z-max-m",
    "--start-alt-m",
    "--mpc",
    "--rejection",
    "--particles",
    "--seed",
    "--ui",
    "--ui-port",
)


class _Configured:
    """``--help``'s text for a settings-backed default: looked up when help is shown."""

    def __init__(self, key: str, values: ConfiguredValues | None) -> None:
        self.key = key
        self.values = values

    def __str__(self) -> str:
        known = {} if self.values is None else self.values()
        if self.key in known:
            value = known[self.key]
            return f"{'none' if value is None else value}, from the configuration's {self.key}"
        return f"the configuration's {self.key}"


def parser(prog: str, description: str, *, epilog: str | None = None) -> argparse.ArgumentParser:
    """An ``argparse`` parser for :func:`add_flags`; no abbreviations (``--fov`` is no flag)."""
    return argparse.ArgumentParser(
        prog=prog, description=description, epilog=epilog, allow_abbrev=False
    )


def add_flags(
    p: argparse.ArgumentParser,
    names: Iterable[str],
    defaults: Mapping[str, Any] | None = None,
    *,
    required: Sequence[str] = (),
    hidden: Sequence[str] = (),
    configured: ConfiguredValues | None = None,
) -> None:
    """Add the flags ``names`` of :data:`FLAGS` to ``p``, each with its default in its help.

    Parameters
    ----------
    defaults : mapping, optional
        ``{"--duration-s": 120.0}``: this command's own default of a flag; a
        :class:`Default` also says what ``--help`` shows for it.
    required : sequence of str
        Flags this command cannot run without.
    hidden : sequence of str
        Flags of a tool's own subprocess protocol, left out of ``--help``.
    configured : callable, optional
        The configured values by dotted key, called when ``--help`` is shown: a
        settings-backed flag left unset shows the value the configuration gives it.

    Raises
    ------
    KeyError
        For a name that is not in the table (a new flag is declared there first), or a
        default for a flag not added.
    """
    own = dict(defaults or {})
    values = None if configured is None else functools.cache(configured)  # once per --help
    for name in names:
        f = FLAGS[name]
        default = own.pop(name, f.default)
        shown: object = None  # None: --help shows the value itself
        if isinstance(default, Default):
            default, shown = default.value, default.shown
        elif default is None and f.setting is not None:
            shown = _Configured(f.setting, values)
        elif default is None or (isinstance(default, tuple | list) and not default):
            shown = f.shown or "none"
        opts = [f.short, f.name] if f.short else [f.name]
        kwargs: dict[str, Any] = {"dest": f.dest}
        if f.action == "store_true":
            kwargs.update(action="store_true", default=bool(default))
        elif f.action == "boolean":
            kwargs.update(action=argparse.BooleanOptionalAction, default=default)
        elif f.action == "append":
            kwargs.update(action="append", default=list(default), metavar=f.metavar)
        else:
            metavar = f.metavar if f.metavar or f.choices else _metavar(f)
            kwargs.update(type=f.type, default=default, choices=f.choices, metavar=metavar)
            if isinstance(default, tuple):
                kwargs["default"] = list(default)
            if f.nargs is not None:
                kwargs["nargs"] = f.nargs
            kwargs["required"] = name in required
        action = p.add_argument(*opts, **kwargs)
        action.help = _help_line(f, action, shown, hidden=name in hidden)
    if own:
        raise KeyError(f"defaults for flags not added: {sorted(own)}")


_UNITS = (("-m-s", "M/S"), ("-deg", "DEG"), ("-hz", "HZ"), ("-ms", "MS"), ("-m", "M"), ("-s", "S"))


def _metavar(f: Flag) -> str:
    """The value's unit (``--z-max-m M``), else ``N`` for a count, ``X`` for a number."""
    for suffix, unit in _UNITS:
        if f.name.endswith(suffix):
            return unit
    if f.type is int:
        return "N"
    return "X" if f.type is float else "TEXT"


def _help_line(f: Flag, action: argparse.Action, shown: object, *, hidden: bool) -> str:
    if hidden:
        return argparse.SUPPRESS
    text = f.help.replace("%", "%%")
    if f.action == "store_true" or action.required:
        return text
    if shown is None:
        default = action.default
        if isinstance(default, list):
            default = " ".join(str(v) for v in default)
        return f"{text} (default: {str(default).replace('%', '%%')})"
    # a lazily looked-up value: argparse fills %(shown_default)s from the action's attributes
    action.shown_default = shown  # type: ignore[attr-defined]
    return f"{text} (default: %(shown_default)s)"


def setting_overrides(args: argparse.Namespace, names: Iterable[str]) -> list[str]:
    """``section.key=value`` overrides from the settings-backed flags that were given.

    In table order, so the more specific flag wins (``--fov-h-deg`` over ``--fov-deg``);
    ``--set`` overrides come last, so they win over every named flag. A flag left unset
    overrides nothing.
    """
    wanted = set(names)
    out: list[str] = []
    for f in FLAGS.values():
        if f.name not in wanted or f.setting is None:
            continue
        value = getattr(args, f.dest, None)
        if value is None:
            continue
        if f.to_settings is not None:
            out += f.to_settings(value)
        elif isinstance(value, bool):
            out.append(f"{f.setting}={'true' if value else 'false'}")
        else:
            out.append(f"{f.setting}={value}")
    return out + list(getattr(args, "set", None) or ())
