"""Atomic writes: whole files or none, with the mode the user's umask gives."""

import os
import stat

import pytest

from migration.atomic import write_atomic, write_json_atomic, write_text_atomic


@pytest.fixture
def umask():
    """Set a umask for one test, then put the previous one back."""
    previous = os.umask(0o022)
    yield lambda mask: os.umask(mask)
    os.umask(previous)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_a_written_file_gets_the_mode_of_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    path = write_text_atomic(tmp_path / "a.txt", "hello")
    assert stat.S_IMODE(path.stat().st_mode) == mode
    reference = tmp_path / "b.txt"
    reference.write_text("hello")  # what open() makes of the same umask
    assert stat.S_IMODE(reference.stat().st_mode) == mode


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = write_text_atomic(tmp_path / "a.txt", "old")

    def fail(file):
        file.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomic(path, fail)
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["a.txt"]


def test_json_is_strict_with_non_finite_numbers_as_null(tmp_path):
    path = write_json_atomic(tmp_path / "m.json", {"x": float("nan"), "y": [1.0, float("inf")]})
    assert path.read_text() == '{\n  "x": null,\n  "y": [\n    1.0,\n    null\n  ]\n}\n'
