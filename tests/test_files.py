"""Every file the harness reads is validated on read (m3l.files): damage is named, never a number."""

from __future__ import annotations

import errno
import os
from collections import namedtuple

import pytest
import torch

from m3l import atomic
from m3l.files import (
    EXIT_DAMAGED,
    EXIT_WRITE,
    DamagedFileError,
    TornRowWarning,
    fault_exit,
    read_csv_rows,
    read_json,
    read_yaml,
    validated_csv_text,
)

LOG = "env_steps,episode_return\r\n64,-3.5\r\n128,-2.25\r\n"
NEED = {"env_steps": "int", "episode_return": "float"}


def test_a_torn_last_row_of_a_log_is_dropped_with_a_warning_naming_file_and_line(tmp_path):
    path = tmp_path / "train_log.csv"
    path.write_text(LOG + "192,-1")  # the append of step 192 was cut short: -1 is not its return
    with pytest.warns(TornRowWarning, match=r"train_log\.csv, line 4: dropped a torn last row"):
        rows = read_csv_rows(path, NEED, append_only=True, fix="fix")
    assert [r["env_steps"] for r in rows] == ["64", "128"]


def test_a_torn_last_row_of_a_whole_file_is_an_error(tmp_path):
    path = tmp_path / "eval.csv"
    path.write_text("return,success\n-39.82,0\n-3")  # -39.82 cut to -3 would become a result
    with pytest.raises(DamagedFileError, match=r"eval\.csv, line 3: ends in the middle of a row.*rerun"):
        validated_csv_text(path, {"return": "float"}, append_only=False, fix="rerun it")


@pytest.mark.parametrize(("body", "fault"), [
    ("64,-3.5\r\n128\r\n192,-1\r\n", r"line 3: 1 fields where the header has 2"),
    ("64,-3.5\r\n128,\r\n", r"line 3: episode_return = '' is not float"),
    ("64,-3.5\r\n1x8,-2\r\n", r"line 3: env_steps = '1x8' is not int"),
    ("64,-3.5,7\r\n", r"line 2: 3 fields where the header has 2"),
])
def test_a_damaged_row_inside_a_log_is_an_error_naming_the_line(tmp_path, body, fault):
    path = tmp_path / "train_log.csv"
    path.write_text("env_steps,episode_return\r\n" + body)
    with pytest.raises(DamagedFileError, match=fault):
        read_csv_rows(path, NEED, append_only=True, fix="fix")


def test_nan_is_a_value_an_empty_field_is_not(tmp_path):
    path = tmp_path / "train_log.csv"
    path.write_text("env_steps,episode_return\n64,nan\n")
    assert read_csv_rows(path, NEED, append_only=True, fix="fix")[0]["episode_return"] == "nan"


def test_garbage_empty_and_headerless_files(tmp_path):
    garbage = tmp_path / "eval.csv"
    garbage.write_bytes(b"return\n1.0\n\xff\xfe\x00\x81\n")
    with pytest.raises(DamagedFileError, match=r"eval\.csv, line 3: not text"):
        validated_csv_text(garbage, {}, append_only=False, fix="fix")
    empty = tmp_path / "summary.csv"
    empty.write_text("")
    with pytest.raises(DamagedFileError, match=r"summary\.csv: empty file"):
        validated_csv_text(empty, {}, append_only=False, fix="fix")
    assert validated_csv_text(empty, {}, append_only=True, fix="fix") == ""  # a log with no rows yet
    other = tmp_path / "train_log.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(DamagedFileError, match=r"line 1: header lacks column\(s\) 'env_steps'"):
        read_csv_rows(other, NEED, append_only=True, fix="fix")


def test_json_and_yaml_name_the_line_and_the_fix(tmp_path):
    done = tmp_path / "done.json"
    done.write_text('{\n  "env_steps": 512,\n  "run_id": "ins')
    with pytest.raises(DamagedFileError, match=r"done\.json, line 3: not JSON .*; delete it"):
        read_json(done, "delete it")
    done.write_text("[1, 2]")
    with pytest.raises(DamagedFileError, match="not an object"):
        read_json(done, "fix")
    config = tmp_path / "config.yaml"
    config.write_text("seed: 0\ntrain:\n  n_envs: [2\n")
    with pytest.raises(DamagedFileError, match=r"config\.yaml, line \d: not YAML"):
        read_yaml(config, "fix")
    config.write_text("")
    with pytest.raises(DamagedFileError, match=r"config\.yaml, line 1: empty"):
        read_yaml(config, "fix")


Usage = namedtuple("Usage", "total used free")


def test_a_full_disk_is_one_line_with_the_path_the_free_space_and_the_size(tmp_path, monkeypatch):
    target = tmp_path / "step_64.pt"
    target.write_bytes(b"old")
    monkeypatch.setattr(atomic.shutil, "disk_usage", lambda _: Usage(10**9, 10**9 - 2048, 2048))
    monkeypatch.setattr(atomic, "open", lambda p, m: _FillsUp(open(p, m), 2048), raising=False)  # noqa: SIM115
    with pytest.raises(atomic.WriteFailed) as caught:
        atomic.atomic_write_bytes(target, lambda f: f.write(b"x" * 5000), size=5000)
    line = str(caught.value)
    assert "\n" not in line and str(target) in line and "ENOSPC" in line
    assert f"2.0 kB free on {tmp_path}" in line and "5.0 kB needed" in line
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["step_64.pt"]  # no temp file left


class _FillsUp:
    """A file whose disk fills after ``room`` bytes, as ENOSPC arrives mid-write."""

    def __init__(self, real, room: int) -> None:
        self.real, self.room = real, room

    def write(self, data) -> int:
        if len(data) > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return self.real.write(data)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.real.close()


def test_enospc_in_the_middle_of_a_write_is_named_and_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic, "open", lambda p, m: _FillsUp(open(p, m), 100), raising=False)  # noqa: SIM115
    with pytest.raises(atomic.WriteFailed, match=r"cannot write .*eval\.csv: No space left on device"):
        atomic.atomic_write_text(tmp_path / "eval.csv", "x" * 1000)
    assert os.listdir(tmp_path) == []


def test_torchs_zip_writer_hides_enospc_in_its_chain_and_it_is_found(tmp_path):
    """What the reported traceback was: torch.save into a file whose disk fills raises
    RuntimeError('... unexpected pos ...') with the OSError in its chain."""
    with open(tmp_path / "ckpt.pt", "wb") as real, pytest.raises(Exception) as caught:  # noqa: PT011
        torch.save({"w": torch.zeros(100_000)}, _FillsUp(real, 4096))
    assert not isinstance(caught.value, OSError)  # torch's own error on top
    assert atomic.write_error(caught.value).errno == errno.ENOSPC


def test_permission_denied_names_the_folder_and_the_user(tmp_path, capsys):
    err = PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "x" / "eval.csv"))
    assert fault_exit(err) == EXIT_WRITE
    line = capsys.readouterr().err.strip()
    assert line.startswith(f"error: cannot write {tmp_path}/x/eval.csv: Permission denied (errno EACCES)")
    assert f"Make {tmp_path}/x writable by this user (uid {os.getuid()})" in line
    assert fault_exit(DamagedFileError(tmp_path / "a.csv", 3, "torn", "fix")) == EXIT_DAMAGED
    assert fault_exit(OSError(errno.EIO, "I/O error")) is None  # not ours to diagnose: propagates
