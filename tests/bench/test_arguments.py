"""The benchmarks' arguments: a count, a size, a budget or a seed out of range is an argparse
error naming the option, before any measurement."""

import pytest

from migration.bench import env_throughput, lbm, report, sac_update, time_to_solved
from migration.bench.arguments import output_file, positive_ints, seeds


@pytest.mark.parametrize(
    "suite, argv, option",
    [
        (env_throughput, ["--agents", "1,0"], "--agents"),
        (env_throughput, ["--rounds", "0"], "--rounds"),
        (env_throughput, ["--threads", "-2"], "--threads"),
        (env_throughput, ["--threads", "1025"], "--threads"),
        (env_throughput, ["--agents", "64,100001"], "--agents"),  # as env.num_agents allows
        (lbm, ["--nx", "-5"], "--nx"),
        (lbm, ["--ny", "0"], "--ny"),
        (lbm, ["--steps", "0"], "--steps"),
        (lbm, ["--threads", "0"], "--threads"),
        (lbm, ["--device", "gpu"], "--device"),
        (lbm, ["--runs", "0"], "--runs"),
        (lbm, ["--device", "cuda:x"], "--device"),
        (lbm, ["--nx", "1000001"], "--nx"),
        (lbm, ["--nx", "200000", "--ny", "200000"], "--nx, --ny"),  # a lattice beyond memory
        (sac_update, ["--widths", "0"], "--widths"),
        (sac_update, ["--batches", "64,-1"], "--batches"),
        (sac_update, ["--threads", "x"], "--threads"),
        (sac_update, ["--rounds", "0"], "--rounds"),
        (sac_update, ["--updates", "0"], "--updates"),
        (sac_update, ["--widths", "4097"], "--widths"),  # as agent.hidden_sizes allows
        (sac_update, ["--batches", "1000001"], "--batches"),
        (sac_update, ["--threads", "1,1025"], "--threads"),
        (sac_update, ["--stored", "100000000000"], "--stored"),  # buffers beyond memory
        (time_to_solved, ["--seeds", "3-1"], "--seeds"),
        (time_to_solved, ["--seeds=-1"], "--seeds"),
        (time_to_solved, ["--seeds", f"0-{2**63}"], "--seeds"),
        (time_to_solved, ["--seeds", "0-99999"], "--seeds"),  # more seeds than any bench runs
        (time_to_solved, ["--budget", "inf"], "--budget"),
        (time_to_solved, ["--budget", "0"], "--budget"),
        (time_to_solved, ["--budget", "nan"], "--budget"),
    ],
)
def test_an_argument_out_of_range_is_refused_naming_the_option(suite, argv, option, capsys):
    with pytest.raises(SystemExit) as refused:
        suite.main(argv)
    assert refused.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("python -m migration.bench ") and f"argument {option}:" in error


SUITES = [env_throughput, lbm, sac_update, time_to_solved]


@pytest.mark.parametrize("suite", SUITES, ids=lambda s: s.__name__.rsplit(".", 1)[-1])
def test_a_records_file_that_cannot_be_written_is_refused_before_measuring(suite, tmp_path, capsys):
    for path, reason in (
        (tmp_path, "a file, not a folder"),
        (tmp_path / "no" / "records.json", "does not exist"),
        (tmp_path / "file" / "records.json", "does not exist"),  # its "folder" a file
    ):
        (tmp_path / "file").touch()
        with pytest.raises(SystemExit) as refused:
            suite.main(["--json", str(path)])
        assert refused.value.code == 2
        error = capsys.readouterr().err.strip().splitlines()[-1]
        assert "argument --json:" in error and reason in error
    assert output_file(str(tmp_path / "records.json")) == str(tmp_path / "records.json")


def test_a_page_that_cannot_be_written_is_refused_before_reading_the_records(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:
        report.main(["--records", str(tmp_path), "--out", str(tmp_path)])
    assert refused.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "argument --out:" in error and "a file, not a folder" in error


def test_an_option_given_with_quick_is_measured_as_given(monkeypatch):
    """--quick presets what is not given: before, it replaced --agents, --rounds (env), --nx,
    --ny, --steps (lbm) and every option of sac as well."""
    asked = []
    monkeypatch.setattr(
        env_throughput, "measure", lambda n, rounds, steps=None: asked.append((n, rounds)) or []
    )
    monkeypatch.setattr(env_throughput, "emit", lambda *args: None)
    env_throughput.main(["--quick", "--agents", "7"])
    assert asked == [(7, 3)]
    asked.clear()
    env_throughput.main(["--quick", "--rounds", "5"])
    assert asked == [(1, 5), (64, 5)]

    measured = []
    monkeypatch.setattr(sac_update, "replay_draws", lambda *args: [])
    monkeypatch.setattr(
        sac_update, "measure", lambda width, batch, *args: measured.append((width, batch)) or []
    )
    monkeypatch.setattr(sac_update, "emit", lambda *args: None)
    sac_update.main(["--quick", "--widths", "8,24"])
    assert measured == [(8, 32), (24, 32)]

    sizes = []
    monkeypatch.setattr(lbm, "copy_bandwidth", lambda nbytes, repeats, device: 1e9)
    monkeypatch.setattr(
        lbm, "fused_mlups", lambda step, layout, *args: sizes.append((layout.nx, layout.ny)) or 1.0
    )
    monkeypatch.setattr(lbm, "emit", lambda *args: None)
    lbm.main(["--quick", "--nx", "40"])
    assert sizes == [(40, 32)]


def test_good_arguments_pass_as_given():
    assert positive_ints("1,64") == "1,64"
    assert seeds("0-4,7") == "0-4,7"
    assert time_to_solved.parse_seeds(seeds("0-2,5")) == [0, 1, 2, 5]
