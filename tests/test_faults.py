"""The fault-injection suite: every injection of scripts/fault_table.py as a test.

Each fault (SIGKILL, a kill's leftovers mid-write, ENOSPC, permission denied, torn, empty and
garbage files, stale locks, a second trainer) is injected at its stage on a copy of one tiny
finished pipeline; the command must either complete with nothing lost, or stop with one line
naming the file and the fault, and complete once the fault is undone. docs/reliability.md is the
table the same injections write (``python scripts/fault_table.py``).
"""

from __future__ import annotations

import shutil

import pytest
from conftest import load_script

faults = load_script("fault_table")


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    return faults.build(tmp_path_factory.mktemp("faults") / "base")


@pytest.mark.parametrize("inject", faults.INJECTIONS, ids=lambda f: f.__name__)
def test_a_fault_is_survived_or_diagnosed_and_nothing_is_lost(inject, finished, tmp_path):
    if inject is faults.dag_two_invocations and faults.snakemake_command() is None:
        pytest.skip("snakemake not installed")
    if getattr(inject, "needs_tmpfs", False) and not faults.tmpfs_mountable():
        pytest.skip("mounting a tmpfs needs root (or CAP_SYS_ADMIN)")
    copy = tmp_path / "tree"
    shutil.copytree(finished.root, copy)
    outcome = inject(faults.Tree(copy))
    assert outcome.survived or outcome.diagnosed, outcome
    assert outcome.lost == 0, outcome


def test_the_table_counts_what_it_shows():
    rows = [faults.Outcome("ENOSPC", "train", False, True, 0, "error: cannot write /r/step_64.pt: No space"),
            faults.Outcome("torn file", "train", True, False, 0, "warning: /r/train_log.csv, line 4: dropped"),
            faults.Outcome("torn file", "aggregate", False, False, 2, "Traceback: ValueError")]
    text = faults.table(rows)
    assert "**Totals: 3 injected, 1 survived, 1 diagnosed, 1 failed, 2 lost.**" in text
    assert "| torn file | survived (train_log.csv) | **FAILED**, **lost 2** |" in text
    assert "| ENOSPC | diagnosed (checkpoint) | - |" in text


def test_one_error_line_naming_the_file_is_a_diagnosis_a_traceback_is_not():
    assert faults.error_line("warning: x\nerror: /r/eval.csv, line 3: torn; rerun\n", "eval.csv", "line 3")
    assert not faults.error_line("error: a\nerror: b eval.csv\n", "eval.csv")
    assert not faults.error_line("Traceback: OSError\nerror: eval.csv\n", "eval.csv")
    assert not faults.error_line("error: something else\n", "eval.csv")
