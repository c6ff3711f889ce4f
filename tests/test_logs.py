"""failures.pt: the first failed validation releases of a training, kept for its figure."""

from types import SimpleNamespace

import pytest
import torch

from migration.checks import DamagedFileError
from migration.logs import FAILURES_KEPT, keep_failures, read_failures


def evaluation(*outcomes):
    smart = [
        {
            "arrived": outcome == "arrived",
            "outcome": outcome,
            "release_time": 10.0 * i,
            "position": torch.full((3, 2), float(i)),
        }
        for i, outcome in enumerate(outcomes)
    ]
    return SimpleNamespace(smart=smart)


def test_the_first_failures_are_kept_once_each(tmp_path):
    path = tmp_path / "failures.pt"
    assert read_failures(path) == []
    keep_failures(path, [evaluation("arrived", "left")], [100])
    keep_failures(path, [evaluation("arrived", "left")], [100])  # repeated by a resumed run
    assert [(f["frames"], f["episode"]) for f in read_failures(path)] == [(100, 1)]
    keep_failures(path, [evaluation("timeout", "left"), evaluation("left")], [200, 300])
    kept = read_failures(path)
    assert len(kept) == FAILURES_KEPT == 2
    assert [(f["frames"], f["episode"], f["outcome"]) for f in kept] == [
        (100, 1, "left"),
        (200, 0, "timeout"),
    ]
    assert torch.equal(kept[1]["position"], torch.zeros(3, 2)) and kept[0]["release_time"] == 10.0


def test_a_damaged_file_is_refused_by_name(tmp_path):
    path = tmp_path / "failures.pt"
    path.write_bytes(b"not a torch file")
    with pytest.raises(DamagedFileError, match="failures.pt is damaged"):
        read_failures(path)
