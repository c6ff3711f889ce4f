"""python -m migration.animate: a GIF of the smart and naive agents through the flow."""

import pytest
from PIL import Image

from migration import animate
from tests.conftest import run_in_process


def test_the_animation_command_writes_a_gif_of_the_run(tiny_run):
    result = run_in_process("migration.animate", str(tiny_run), "--max-frames", "3", "--fps", "5")
    assert result.returncode == 0, result.stderr[-3000:]
    gif = tiny_run / "eval" / "animation.gif"
    assert str(gif) in result.stdout
    with Image.open(gif) as image:
        assert image.format == "GIF"
        assert image.n_frames == 3  # the first, a middle and the last step
        assert image.size[0] > 400


def test_an_episode_the_run_does_not_have_is_refused_by_name(tiny_run, capsys):
    with pytest.raises(SystemExit) as stop:
        animate.main([str(tiny_run), "--episode", "101"])  # of the 101 of the test set
    assert stop.value.code == 1
    assert capsys.readouterr().err.startswith("error: --episode=101 is not allowed")
