"""The time-to-the-bar suite's warm-up."""

import tempfile

from migration.bench.time_to_solved import TINY_TRAINING, warm_up


def test_the_warm_up_compiles_the_update_where_ci_is_set_and_leaves_it_in_the_cache_alone(
    tmp_path, monkeypatch, capfd
):
    """The warm-up's training compiles the SAC update in a fresh process with empty caches, so
    Inductor lowers its graph. Wherever ``CI`` is set (GitHub Actions sets it), Inductor runs a
    check meant for torch's own CI on the fallbacks it makes: ReLU's backward, kept
    undecomposed, must not meet it (a failed compile falls back to eager with a warning)."""
    monkeypatch.setenv("CI", "true")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    monkeypatch.setenv("MIGRATION_COMPILE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "runs"))  # the warm-up's run folder
    (tmp_path / "runs").mkdir()
    overrides = [*TINY_TRAINING, "agent.compile=true", "agent.activation=relu"]
    assert warm_up(overrides, budget=300) > 0
    assert "compiled without a cache" not in capfd.readouterr().err
    assert len(list((tmp_path / "cache").glob("*.bin"))) == 1
    assert list((tmp_path / "runs").iterdir()) == []  # the run folder removed
