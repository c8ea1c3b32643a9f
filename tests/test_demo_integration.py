"""The whole loop over real sockets: Mosquitto, sim-vehicle, replay and tracker processes.

A walking scenario at twice real time for 120 simulated seconds, through
``gcs-tracker demo`` (each part its own process, MQTT over TCP, MAVLink over UDP, one
scaled clock). The vehicle must take off, track, and end hovering (or landing); and the
live session's metrics must agree with the offline simulator's (gcs_tracker/sim/
closed_loop.py, the core Tracker against the same truth model) on the same scenario and
seed: the live loop adds real sockets, a real autopilot's handshake, telemetry
sampling and scheduling, not different physics or control.

The speed is one this shared 2-core machine holds under load. Every limit of the loop
is in scaled time and stays so: at 4x the tracker's 1 s stale-command limit is 0.25 s
of wall time, and a loaded machine that keeps the tracker's worker off a core that long
has really left the simulated vehicle flying a 1 s old attitude, so the service rightly
stops (TRACKER_STALLED); that limit is tested on virtual time in tests/test_app.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings
from gcs_tracker.tools.demo import DemoOptions, run_demo

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]

SEED = 0
DURATION_S = 120.0
SPEED = 2.0  # 60 s of wall time; the stale-command limit is 0.5 wall s at this speed
FOV_DEG = 40.0  # narrower than the default 70: the planner climbs, the altitudes say more
PARTICLES = 200  # the configuration's


def _offline_metrics(out: Path, scored_s: float) -> dict[str, float]:
    """The demo's offline twin: its scenario over its scored stretch, from its start state
    (:mod:`gcs_tracker.tools.demo_twin`; only that twin is flown)."""
    from threadpoolctl import threadpool_limits

    from gcs_tracker.tools.demo_twin import live_start, offline_twins

    settings = [f"camera.fov_h_deg={FOV_DEG}", f"camera.fov_v_deg={FOV_DEG}",
                f"estimator.n_particles={PARTICLES}"]  # fmt: skip
    params = load_settings(DEFAULT_CONFIG, settings).to_tracker_params()
    assert params.camera.gimbaled
    with threadpool_limits(limits=1, user_api="blas"):
        twins = offline_twins(params, "walk", SEED, False, DURATION_S, live_start(out), scored_s,
                              names=("live_start",))  # fmt: skip
    return twins["live_start"].metrics


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_full_loop_tracks_like_the_offline_simulator(
    mosquitto_broker: tuple[str, int], tmp_path: Path, autopilot: str
) -> None:
    """As PX4 and as ArduCopter: the same tracking, each left in its own hold mode."""
    host, port = mosquitto_broker
    out = tmp_path / "demo"
    metrics = run_demo(
        DemoOptions(
            duration_s=DURATION_S,
            speed=SPEED,
            scenario="walk",
            camera="gimbaled",
            fov_deg=FOV_DEG,
            mqtt=f"mqtt://{host}:{port}",
            out=out,
            seed=SEED,
            particles=PARTICLES,
            autopilot=autopilot,
        )
    )
    # the artefacts the README promises
    for name in ("vehicle.jsonl", "targets.jsonl", "metrics.json", "demo.png"):
        assert (out / name).stat().st_size > 0, name
    written = json.loads((out / "metrics.json").read_text())
    for key in ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m",
                "mean_tilt_deg", "p95_tilt_deg", "tilt_over_40_s", "peak_altitude_m",
                "z_max_m", "limits", "camera", "fov_h_deg", "fov_v_deg"):  # fmt: skip
        assert key in written
    assert written["camera"] == "gimbaled" and written["fov_h_deg"] == pytest.approx(FOV_DEG)
    # the limits every study is held to hold live, against the tracker's own ceiling
    z_max_m = load_settings(DEFAULT_CONFIG).altitude.z_max_m
    assert written["z_max_m"] == z_max_m
    assert written["limits"] == {"tilt_over_40_max_s": 1.0, "tilt_over_40_ok": True,
                                 "peak_max_m": z_max_m + 0.5, "peak_ok": True}  # fmt: skip

    # took off, tracked the whole replay, stopped cleanly, left the vehicle hovering
    vehicle = [json.loads(line) for line in (out / "vehicle.jsonl").read_text().splitlines()]
    assert metrics["took_off"]
    assert max(r["alt_m"] for r in vehicle) > 25.0
    assert metrics["duration_s"] > DURATION_S - 2.0  # scored (in OFFBOARD / GUIDED) all along
    assert metrics["n_targets"] == 5
    assert metrics["tracker_exit_code"] == 0
    hold, land = {"px4": ("AUTO.LOITER", "AUTO.LAND"), "ardupilot": ("LOITER", "LAND")}[autopilot]
    assert metrics["final_mode"] in (hold, land)
    assert metrics["final_armed"] or metrics["final_alt_m"] < 0.5  # hovering, or landed
    assert metrics["final_alt_m"] > 5.0 or metrics["final_mode"] == land
    status = [json.loads(line) for line in (out / "status.jsonl").read_text().splitlines()]
    assert status[-1]["intake"]["accepted"] >= 5 * DURATION_S * 0.95
    # no allow-list in the demo: each target's first fix is held until its second confirms it
    assert status[-1]["fix_rejections"] == {"unconfirmed": 5}
    assert status[-1]["service"]["step_errors"] == 0

    # the command-line checks below, each its own process, run while the twin flies here
    dumps = {name: Command(mavlogdump_cmd(out / name), out / f"dump-{name}")
             for name in ("tracker.tlog", "vehicle.tlog")}  # fmt: skip
    scores = {(log, camera): Command(score_cmd(out / log, out, camera), out / f"{log}-{camera}")
              for log in ("tracker.tlog", "vehicle.jsonl")
              for camera in ("gimbaled", "fixed")}  # fmt: skip

    # the same targets offline, over the scored stretch from the same start: within a few
    # points, and similar altitude and effort
    offline = _offline_metrics(out, float(metrics["duration_s"]))
    keys = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "mean_tilt_deg",
            "p95_tilt_deg", "tilt_over_40_s", "peak_altitude_m")  # fmt: skip
    print("live   ", {k: round(metrics[k], 2) for k in keys})
    print("offline", {k: round(offline[k], 2) for k in keys})
    assert abs(metrics["out_of_frame_pct"] - offline["out_of_frame_pct"]) <= 3.0
    assert metrics["mean_altitude_m"] == pytest.approx(offline["mean_altitude_m"], rel=0.15)
    assert abs(metrics["normalized_flight_time_pct"] - offline["normalized_flight_time_pct"]) <= 2.0
    assert abs(metrics["mean_tilt_deg"] - offline["mean_tilt_deg"]) <= 2.0
    # one definition; live leans 1.5-2.2 deg more at p95 in steady tracking (measured
    # against this twin, PX4 and ArduCopter alike: an open gap of the live path)
    assert abs(metrics["p95_tilt_deg"] - offline["p95_tilt_deg"]) <= 3.0

    # the session's .tlog files: readable by mavlogdump.py, and scored as the JSONL is
    for name, dump in dumps.items():
        kinds = message_counts(dump.output())
        assert kinds["HEARTBEAT"] > 50, (name, kinds)
        assert kinds["ATTITUDE"] > 1000 and kinds["SET_ATTITUDE_TARGET"] > 1000, (name, kinds)
    from_tlog = json.loads(scores["tracker.tlog", "gimbaled"].output())
    from_jsonl = json.loads(scores["vehicle.jsonl", "gimbaled"].output())
    print("score from tracker.tlog", from_tlog["out_of_frame_pct"], "from JSONL",
          from_jsonl["out_of_frame_pct"])  # fmt: skip
    assert abs(from_tlog["out_of_frame_pct"] - from_jsonl["out_of_frame_pct"]) <= 0.5
    assert from_tlog["mean_altitude_m"] == pytest.approx(from_jsonl["mean_altitude_m"], abs=0.2)
    assert abs(from_tlog["mean_tilt_deg"] - from_jsonl["mean_tilt_deg"]) <= 0.3
    assert abs(from_tlog["p95_tilt_deg"] - from_jsonl["p95_tilt_deg"]) <= 0.5
    assert from_tlog["tilt_over_40_s"] == pytest.approx(from_jsonl["tilt_over_40_s"], abs=0.2)
    assert from_tlog["peak_altitude_m"] == pytest.approx(from_jsonl["peak_altitude_m"], abs=0.5)
    assert from_jsonl["z_max_m"] == written["z_max_m"]  # score's default: the configuration's
    # the same flight seen by a fixed camera (tilt moves the footprint): frames are lost,
    # and the tlog must lose the same ones
    fixed_tlog = json.loads(scores["tracker.tlog", "fixed"].output())
    fixed_jsonl = json.loads(scores["vehicle.jsonl", "fixed"].output())
    print("fixed camera: tlog", fixed_tlog["out_of_frame_pct"], "JSONL",
          fixed_jsonl["out_of_frame_pct"])  # fmt: skip
    assert abs(fixed_tlog["out_of_frame_pct"] - fixed_jsonl["out_of_frame_pct"]) <= 0.5
    assert fixed_jsonl["out_of_frame_pct"] > from_jsonl["out_of_frame_pct"]  # frames are lost
    assert from_jsonl["out_of_frame_pct"] == pytest.approx(metrics["out_of_frame_pct"])
    assert metrics["from_tlog"]["out_of_frame_pct"] == pytest.approx(from_tlog["out_of_frame_pct"])


class Command:
    """A command line started now, its output in the files ``stem``.out and ``stem``.err
    (no pipe to fill while the test computes something else); :meth:`output` waits."""

    def __init__(self, cmd: list[str], stem: Path) -> None:
        import subprocess

        self.cmd = cmd
        self._out, self._err = (stem.with_name(f"{stem.name}.{end}") for end in ("out", "err"))
        with self._out.open("wb") as out, self._err.open("wb") as err:
            self._proc = subprocess.Popen(cmd, stdout=out, stderr=err)

    def output(self, timeout_s: float = 120.0) -> str:
        """Its standard output; AssertionError if it failed."""
        code = self._proc.wait(timeout=timeout_s)
        assert code == 0, (self.cmd, self._err.read_text(errors="replace"))
        return self._out.read_text()


def mavlogdump_cmd(path: Path) -> list[str]:
    """pymavlink's ``mavlogdump.py`` listing a tlog's HEARTBEAT, ATTITUDE and
    SET_ATTITUDE_TARGET messages."""
    import shutil
    import sys

    script = shutil.which("mavlogdump.py", path=str(Path(sys.executable).parent))
    assert script is not None, "pymavlink's mavlogdump.py is not installed"
    return [sys.executable, script, "--types", "HEARTBEAT,ATTITUDE,SET_ATTITUDE_TARGET", str(path)]


def message_counts(listing: str) -> dict[str, int]:
    """How many of each message a ``mavlogdump.py`` listing has."""
    counts: dict[str, int] = {}
    for line in listing.splitlines():
        words = line.split()
        if len(words) > 2:
            counts[words[2]] = counts.get(words[2], 0) + 1
    return counts


def score_cmd(vehicle_log: Path, out: Path, camera: str) -> list[str]:
    """``gcs-tracker score --json`` on a vehicle log, as a user runs it."""
    import sys

    return [sys.executable, "-m", "gcs_tracker.cli", "score", f"--vehicle-log={vehicle_log}",
            f"--targets-log={out / 'targets.jsonl'}", f"--status-log={out / 'status.jsonl'}",
            f"--camera={camera}", f"--fov-deg={FOV_DEG}", "--json"]  # fmt: skip


def test_two_demos_cannot_share_an_output_directory(tmp_path: Path) -> None:
    import fcntl

    from gcs_tracker.tools.demo import DemoError

    out = tmp_path / "shared"
    out.mkdir()
    with (out / ".demo.lock").open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running demo holds it
        with pytest.raises(DemoError, match="another demo"):
            run_demo(DemoOptions(out=out, mqtt="mqtt://127.0.0.1:1"))
    assert not (out / "vehicle.jsonl").exists()  # nothing started, nothing written
