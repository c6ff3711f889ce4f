"""JSON outputs: the benchmark record format and strict JSON everywhere."""

import json
import math

from migration.atomic import write_json_atomic
from migration.bench.results import Record, command_line, emit


def test_records_are_written_as_strict_json_after_the_machine_and_the_command(tmp_path):
    path = tmp_path / "bench.json"
    command = command_line("lbm", ["--quick", "--json", str(path)])
    records = [Record("lbm/mlups", 120.0, "MLUPS", 240.0), Record("train/seconds", math.nan, "s")]
    emit(records, path, command)
    text = path.read_text()
    assert "NaN" not in text  # a figure that was not measured is null, not a non-JSON NaN
    machine, provenance, measured, missing = json.loads(text)
    assert machine["name"].startswith("machine/") and machine["unit"] == "cores"
    assert provenance["name"] == f"command/python -m migration.bench lbm --quick --json {path}"
    assert provenance["unit"] == "unix time" and provenance["value"] > 1.7e9  # after 2023
    assert measured == {
        "name": "lbm/mlups",
        "value": 120.0,
        "unit": "MLUPS",
        "limit": 240.0,
        "ratio": 0.5,
    }
    assert missing == {
        "name": "train/seconds",
        "value": None,
        "unit": "s",
        "limit": None,
        "ratio": None,
    }


def test_the_command_is_quoted_as_a_shell_would_read_it():
    assert command_line("train", ["--seeds", "0-4", "agent.hidden_sizes=[64, 64]"]) == (
        "python -m migration.bench train --seeds 0-4 'agent.hidden_sizes=[64, 64]'"
    )


def test_every_json_output_writes_an_unmeasured_figure_as_null(tmp_path):
    path = write_json_atomic(
        tmp_path / "metrics.json",
        {"angle_correlation": math.nan, "runs": [{"ratio": math.inf}, (1.5, -math.inf)]},
    )
    assert json.loads(path.read_text()) == {
        "angle_correlation": None,
        "runs": [{"ratio": None}, [1.5, None]],
    }
