import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from agents.atomic_file import atomic_write
from agents.e3t import append_csv
from agents.run_folder import RESUME_FILE, save_resume


def test_a_finished_write_replaces_the_target_and_leaves_no_temporary_file(tmp_path: Path):
    target = tmp_path / "sub" / "state.json"
    with atomic_write(target) as tmp:
        assert tmp.parent == target.parent and tmp.name.endswith(".tmp")
        tmp.write_text('{"step": 2}')
        assert not target.exists()  # nothing is visible before the block ends
    assert json.loads(target.read_text()) == {"step": 2}
    assert [p.name for p in target.parent.iterdir()] == ["state.json"]


def test_a_writer_that_raises_leaves_the_old_file_and_no_temporary_file(tmp_path: Path):
    target = tmp_path / "state.json"
    target.write_text("old")
    with pytest.raises(ValueError, match="disk full"), atomic_write(target) as tmp:
        tmp.write_text("half of the new")
        raise ValueError("disk full")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_two_writers_of_one_target_get_different_temporary_files(tmp_path: Path):
    target = tmp_path / "manifest.json"
    with atomic_write(target) as first, atomic_write(target) as second:
        assert first != second
        first.write_text("first")
        second.write_text("second")
    assert target.read_text() == "first"  # the outer block ends last and wins, whole


def test_a_process_killed_mid_write_leaves_the_old_file_whole(tmp_path: Path):
    target = tmp_path / "state.txt"
    target.write_text("old")
    script = (
        "import os, signal, sys\n"
        "from agents.atomic_file import atomic_write\n"
        "with atomic_write(sys.argv[1]) as tmp:\n"
        "    with tmp.open('w') as f:\n"
        "        f.write('half of the new'); f.flush()\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    done = subprocess.run([sys.executable, "-c", script, str(target)], cwd=Path(__file__).parents[2])
    assert done.returncode == -signal.SIGKILL
    assert target.read_text() == "old"
    leftovers = [p for p in tmp_path.iterdir() if p != target]
    assert len(leftovers) == 1 and leftovers[0].suffix == ".tmp"  # what shipping a run folder skips


def test_a_failed_resume_save_keeps_the_previous_resume_state_loadable(tmp_path: Path):
    save_resume(tmp_path, {"update": 3, "weights": torch.ones(2)})
    with pytest.raises(Exception):  # noqa: B017 - whatever pickle raises for a lambda
        save_resume(tmp_path, {"update": 4, "unpicklable": lambda: None})
    loaded = torch.load(tmp_path / RESUME_FILE, weights_only=True)
    assert loaded["update"] == 3 and torch.equal(loaded["weights"], torch.ones(2))
    assert sorted(os.listdir(tmp_path)) == [RESUME_FILE]


def test_a_metrics_file_rewritten_for_new_columns_keeps_every_row(tmp_path: Path):
    path = tmp_path / "metrics.csv"
    append_csv(path, {"step": 1.0, "a": 2.0})
    append_csv(path, {"step": 2.0, "a": 3.0, "b": 4.0})
    assert path.read_text().splitlines() == ["step,a,b", "1.0,2.0,", "2.0,3.0,4.0"]
    assert sorted(os.listdir(tmp_path)) == ["metrics.csv"]
