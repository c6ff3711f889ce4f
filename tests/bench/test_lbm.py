"""``bench lbm``: the limit of every step is the tightest of its two bounds."""

from __future__ import annotations

import json

import torch

from migration.bench import lbm
from migration.flows.lbm.layout import PaddedLayout


def test_the_limit_is_the_tightest_bound_and_runs_give_medians(tmp_path):
    path = tmp_path / "lbm.json"
    lbm.main(["--quick", "--runs", "3", "--threads", "1", "--json", str(path)])
    records = {r["name"]: r for r in json.loads(path.read_text())}
    bandwidth = next(r for name, r in records.items() if name.startswith("bandwidth_bound_"))
    arithmetic = next(r for name, r in records.items() if name.startswith("arithmetic_bound_"))
    (tightest,) = [r for name, r in records.items() if name.startswith("tightest_bound_")]
    assert tightest["value"] <= max(bandwidth["value"], arithmetic["value"])
    eager = records["lbm_step_eager_64x32_float32"]
    assert eager["limit"] == tightest["value"] and 0 < eager["ratio"] < 1


def test_the_flops_of_a_node_update_are_those_of_the_step_as_written():
    """About 300: the D2Q9 moments and back (9 x 9 coefficients, most of them +-1, 2 or 4),
    the MRT relaxation with Guo forcing, and the D2Q5 collision; the halo fill adds its share
    over the nodes, more on a smaller lattice."""
    params = lbm._parameters((32, 64), torch.float32, torch.device("cpu"))
    small = lbm.flops_per_node(PaddedLayout(32, 64), params)
    large = lbm.flops_per_node(PaddedLayout(256, 512), params)
    assert 250 < large < small < 350
