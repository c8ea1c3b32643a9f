"""Study reports state the settings the study actually ran with."""

from __future__ import annotations

from pathlib import Path

from gcs_tracker.sim.closed_loop import SimConfig
from gcs_tracker.sim.studies import run_study, session_text
from gcs_tracker.sim.study_report import write_rejection
from gcs_tracker.sim.traces import load_catalogue


def test_report_header_states_the_sessions_the_study_ran(tmp_path: Path) -> None:
    """Not the defaults (300 s, 1 Hz, 200 particles): the rows' own settings."""
    rows = run_study(
        "rejection",
        1,
        seed=2,
        traces_by_kind={"walk": load_catalogue("walk")},
        sim=SimConfig(duration_s=20.0, gps_rate_hz=2.0),
        n_particles=17,
        workers=1,
        progress=False,
    )
    for r in rows:
        assert (r["duration_s"], r["gps_rate_hz"], r["n_particles"]) == (20.0, 2.0, 17)
        assert (r["horizon_s"], r["dt_s"]) == (5.0, 0.1)
    md_path = write_rejection(rows, tmp_path, 3.0)[0]
    header = md_path.read_text().splitlines()[2]
    assert "1 runs per configuration, seed 2" in header
    assert "20 s sessions, 2 Hz GPS fixes, H = 5 s, dt = 0.1 s, 17 particles per target" in header
    assert "300 s" not in header and "200 particles" not in header and "1 Hz" not in header


def test_session_text_names_every_value_and_what_is_missing() -> None:
    rows = [
        {"duration_s": 60.0, "gps_rate_hz": 1.0, "horizon_s": 5.0, "dt_s": 0.1, "n_particles": 50},
        {"duration_s": 120.0, "gps_rate_hz": 1.0, "horizon_s": 5.0, "dt_s": 0.1, "n_particles": 50},
    ]
    text = session_text(rows)
    assert text.startswith("60 / 120 s sessions, 1 Hz GPS fixes, H = 5 s, dt = 0.1 s, 50 particles")
    missing = session_text([{"runs": 3}])
    assert missing.startswith("duration_s not recorded, gps_rate_hz not recorded")
