"""README's exit-code table lists every ExitReason (and the configuration error) with
its value, so the table and the code cannot drift apart."""

from __future__ import annotations

import re
from pathlib import Path

from gcs_tracker.config.run import CONFIG_ERROR_EXIT
from gcs_tracker.service.domain.exit_reasons import ExitReason

README = Path(__file__).resolve().parents[1] / "README.md"
ROW = re.compile(r"^\s*\|\s*(\d+)\s*\|\s*([A-Z_]+)\s*\|(.*)\|\s*$")


def exit_code_rows(text: str) -> dict[str, int]:
    """name -> code of every ``| code | NAME | ... |`` row in ``text``."""
    rows: dict[str, int] = {}
    for line in text.splitlines():
        if (m := ROW.match(line)) is not None:
            name = m.group(2)
            assert name not in rows, f"{name} is listed twice"
            rows[name] = int(m.group(1))
    return rows


def test_the_readme_table_lists_every_exit_reason_with_its_value() -> None:
    rows = exit_code_rows(README.read_text(encoding="utf-8"))
    expected = {r.name: int(r) for r in ExitReason} | {"CONFIG_ERROR": CONFIG_ERROR_EXIT}
    assert rows == expected


def test_the_parser_sees_a_wrong_or_missing_row() -> None:
    good = "| 0 | STOPPED | m | v |\n| 7 | TRACKER_STALLED | m | v |\n"
    assert exit_code_rows(good) == {"STOPPED": 0, "TRACKER_STALLED": 7}
    assert exit_code_rows(good.replace("| 7 |", "| 8 |"))["TRACKER_STALLED"] == 8
