"""Every benchmark suite runs end to end in its quick form and writes a list of records."""

import json
import math
import tempfile

from migration.bench.time_to_solved import TINY_TRAINING, warm_up
from tests.conftest import run_in_process

SUITES = ("env", "lbm", "sac", "train")
RECORD_KEYS = {"name", "value", "unit", "limit", "ratio"}


def test_every_suite_writes_a_list_of_records_in_its_quick_form(tmp_path):
    for suite in SUITES:
        path = tmp_path / f"{suite}.json"
        result = run_in_process("migration.bench", suite, "--quick", "--json", str(path))
        assert result.returncode == 0, f"{suite}: {result.stderr[-3000:]}"
        records = json.loads(path.read_text())
        assert isinstance(records, list) and records, suite
        assert records[0]["name"].startswith("machine/") and records[0]["value"] >= 1  # cores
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


def test_the_time_to_solved_warm_up_leaves_the_compiled_update_in_the_cache_and_no_folder(
    tmp_path, monkeypatch
):
    monkeypatch.setenv("MIGRATION_COMPILE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the warm-up's run folder
    overrides = [*TINY_TRAINING, "agent.compile=true"]
    assert warm_up(overrides, budget=300) > 0
    assert len(list((tmp_path / "cache").glob("*.bin"))) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["cache"]  # the run folder removed


def test_the_sac_suite_gives_every_timed_update_a_batch_no_update_has_written_into(monkeypatch):
    # the loss writes its TD errors into its batch, and a compiled update is specialised on the
    # batch's keys: a batch used twice fails its guards
    import migration.bench.sac_update as sac_update

    def checking_mode(mode, width, activation="relu"):
        def step(batch):
            assert "td_error" not in batch, "a batch an update has written into"
            batch.set("td_error", batch["action"][:, 0])
            return batch

        return step

    monkeypatch.setattr(sac_update, "make_mode", checking_mode)
    monkeypatch.setattr(sac_update, "update_flops", lambda width, batch_size: 1)
    records = sac_update.measure(16, 8, 1, ["eager", "compiled"], rounds=2, updates=9)
    assert {r.name for r in records} >= {"sac/eager/2x16/relu/batch=8/threads=1"}
