"""``python -m migration.bench peer``: ours and Stable-Baselines3's SAC side by side (the extra
``peers``); only its quick form runs here, and nothing is timed."""

import json
import math

import pytest

from migration.bench.peer import ratio
from migration.bench.report import render
from tests.conftest import run_in_process

SIDES = ("ours", "sb3")
FIGURES = ("seconds_to_solved", "env_steps", "updates")


def test_bench_peer_quick_trains_both_sides_and_writes_their_records(tmp_path):
    pytest.importorskip(
        "stable_baselines3", reason="the peer benchmark needs the extra peers (Stable-Baselines3)"
    )
    path = tmp_path / "peer.json"
    result = run_in_process("migration.bench", "peer", "--quick", "--json", str(path))
    assert result.returncode == 0, result.stderr[-3000:]
    records = json.loads(path.read_text())
    assert records[0]["name"].startswith("machine/")
    assert records[1]["name"] == f"command/python -m migration.bench peer --quick --json {path}"
    by_name = {record["name"]: record for record in records}
    assert len(by_name) == len(records)
    for side in SIDES:
        for figure in FIGURES:
            assert f"peer/{side}/{figure}" in by_name
        # both ran to their last evaluation: the steps and updates they reached
        assert by_name[f"peer/{side}/env_steps"]["limit"] == 2048
        assert by_name[f"peer/{side}/updates"]["limit"] > 0
    for name in ("peer/ratio/seconds", "peer/ratio/env_steps"):
        assert by_name[name]["unit"].startswith("ours/SB3")
    for record in records:
        for key in ("value", "limit", "ratio"):
            value = record[key]
            assert value is None or (isinstance(value, int | float) and math.isfinite(value))
    (tmp_path / "records").mkdir()
    path.rename(tmp_path / "records" / "peer.json")
    assert "| `peer/ratio/seconds` |" in render(tmp_path / "records")


def test_a_side_that_never_met_the_bar_leaves_a_bound_of_the_ratio():
    assert ratio(100.0, 400.0, 1500.0, 1500.0) == (0.25, "ours/SB3")
    value, unit = ratio(100.0, math.nan, 1500.0, 1500.0)
    assert value == 100.0 / 1500.0 and "at most" in unit
    value, unit = ratio(math.nan, 300.0, 1500.0, 1500.0)
    assert value == 5.0 and "at least" in unit
    value, unit = ratio(math.nan, math.nan, 1500.0, 1500.0)
    assert math.isnan(value) and "neither" in unit
