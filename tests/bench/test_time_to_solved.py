"""The time-to-the-bar suite's warm-up."""

import tempfile

from migration.bench.time_to_solved import TINY_TRAINING, warm_up


def test_the_time_to_solved_warm_up_leaves_the_compiled_update_in_the_cache_and_no_folder(
    tmp_path, monkeypatch
):
    monkeypatch.setenv("MIGRATION_COMPILE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the warm-up's run folder
    overrides = [*TINY_TRAINING, "agent.compile=true"]
    assert warm_up(overrides, budget=300) > 0
    assert len(list((tmp_path / "cache").glob("*.bin"))) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["cache"]  # the run folder removed
