"""The benchmarks' arguments: a count, a size, a budget or a seed out of range is an argparse
error naming the option, before any measurement."""

import pytest

from migration.bench import env_throughput, lbm, sac_update, time_to_solved
from migration.bench.arguments import positive_ints, seeds


@pytest.mark.parametrize(
    "suite, argv, option",
    [
        (env_throughput, ["--agents", "1,0"], "--agents"),
        (env_throughput, ["--rounds", "0"], "--rounds"),
        (env_throughput, ["--threads", "-2"], "--threads"),
        (lbm, ["--nx", "-5"], "--nx"),
        (lbm, ["--ny", "0"], "--ny"),
        (lbm, ["--steps", "0"], "--steps"),
        (lbm, ["--threads", "0"], "--threads"),
        (lbm, ["--device", "gpu"], "--device"),
        (sac_update, ["--widths", "0"], "--widths"),
        (sac_update, ["--batches", "64,-1"], "--batches"),
        (sac_update, ["--threads", "x"], "--threads"),
        (sac_update, ["--rounds", "0"], "--rounds"),
        (sac_update, ["--updates", "0"], "--updates"),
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


def test_good_arguments_pass_as_given():
    assert positive_ints("1,64") == "1,64"
    assert seeds("0-4,7") == "0-4,7"
    assert time_to_solved.parse_seeds(seeds("0-2,5")) == [0, 1, 2, 5]
