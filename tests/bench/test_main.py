"""``python -m migration.bench <suite>``: every suite runs end to end in its quick form and
writes a list of records that ``python -m migration.bench report`` reads back."""

import json
import math

from migration.bench.__main__ import SUITES
from migration.bench.report import render
from tests.conftest import run_in_process

MEASURING = ("env", "lbm", "sac", "train")  # peer needs an extra: tests/bench/test_peer.py
RECORD_KEYS = {"name", "value", "unit", "limit", "ratio"}


def test_every_suite_writes_a_list_of_records_in_its_quick_form(tmp_path):
    assert sorted(SUITES) == sorted([*MEASURING, "peer", "report"])
    for suite in MEASURING:
        path = tmp_path / f"{suite}.json"
        result = run_in_process("migration.bench", suite, "--quick", "--json", str(path))
        assert result.returncode == 0, f"{suite}: {result.stderr[-3000:]}"
        records = json.loads(path.read_text())
        assert isinstance(records, list) and records, suite
        assert records[0]["name"].startswith("machine/") and records[0]["value"] >= 1  # cores
        command = f"command/python -m migration.bench {suite} --quick --json {path}"
        assert records[1]["name"] == command and records[1]["unit"] == "unix time"
        for record in records:
            assert set(record) == RECORD_KEYS, (suite, record)
            assert isinstance(record["name"], str) and isinstance(record["unit"], str)
            for key in ("value", "limit", "ratio"):
                value = record[key]
                assert value is None or (isinstance(value, (int, float)) and math.isfinite(value))
            if record["limit"] and record["value"] is not None:
                assert record["ratio"] == record["value"] / record["limit"]
        names = [record["name"] for record in records]
        assert len(names) == len(set(names)), f"{suite}: names repeat"
    env_names = {record["name"] for record in json.loads((tmp_path / "env.json").read_text())}
    assert {"env/raw_kernel/N=64", "env/rollout/N=64", "env/collector/N=64"} <= env_names
    # what the suites write, the report reads: a table for each, none "not measured"
    page = render(tmp_path)
    assert page.count("| record | value | unit | limit | ratio |") == len(MEASURING)
    assert page.count("Not measured yet") == 1  # the peer suite's, not run here
