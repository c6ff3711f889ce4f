"""The start guard: a refused start removes what it created and puts back what it overwrote,
whichever Hydra app it is."""

from migration.hydra_start import remember, undo_start
from tests.conftest import run_in_process


def test_undo_removes_only_what_the_start_created_and_puts_back_what_it_overwrote(tmp_path):
    folder = tmp_path / "run"
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "config.yaml").write_text("before\n")
    (folder / "mine.txt").write_text("the user's")
    remember(folder, (".hydra",))
    (folder / ".hydra" / "config.yaml").write_text("overwritten by Hydra\n")
    (folder / ".hydra" / "hydra.yaml").write_text("new\n")
    (folder / "new" / "deep").mkdir(parents=True)
    (folder / "new" / "deep" / "file").write_text("x")
    undo_start(folder)
    assert sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")) == [
        ".hydra",
        ".hydra/config.yaml",
        "mine.txt",
    ]
    assert (folder / ".hydra" / "config.yaml").read_text() == "before\n"


def test_a_folder_the_start_made_goes_and_one_it_did_not_remember_stays(tmp_path):
    made, unknown = tmp_path / "made", tmp_path / "unknown"
    remember(made, (".hydra",))
    (made / ".hydra").mkdir(parents=True)
    (made / ".hydra" / "config.yaml").write_text("x")
    unknown.mkdir()
    (unknown / "file").write_text("x")
    undo_start(made)
    undo_start(unknown)
    assert not made.exists() and (unknown / "file").is_file()


def test_a_refused_simulation_into_a_users_folder_leaves_the_users_files(tmp_path):
    folder = tmp_path / "mine"
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "notes.txt").write_text("mine")
    result = run_in_process("migration.simulate", "flow.ra=-1", f"hydra.run.dir={folder}")
    assert result.returncode == 2 and result.stderr.startswith("error: flow.ra=")
    assert sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")) == [
        ".hydra",
        ".hydra/notes.txt",
    ]


def test_a_refused_recording_start_leaves_no_folder(tmp_path):
    folder = tmp_path / "new"
    result = run_in_process("migration.record", "threads=0", f"hydra.run.dir={folder}")
    assert result.returncode == 2 and not folder.exists()
