"""m3l.catalog is the one home of the name tables: nothing else defines them, the Snakefile and
the report agree on which figure reads which table, and loading a spec imports no simulator."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

from m3l import catalog
from m3l.catalog import RESULT_FIGURE_TABLES, RESULT_FIGURES
from m3l.figures import report as rp
from m3l.spec.load import parse_spec

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "m3l"
CATALOG_NAMES = {name for name in vars(catalog) if name.isupper()}


def _imported_after(module: str) -> set[str]:
    """Top-level package names in sys.modules after importing ``module`` in a fresh interpreter."""
    code = f"import sys; import {module}; print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    return set(out.stdout.split())


def test_the_catalog_imports_only_the_standard_library():
    extra = _imported_after("m3l.catalog") - _imported_after("sys") - set(sys.stdlib_module_names) - {"m3l"}
    assert not extra, f"m3l.catalog pulls in {sorted(extra)}"


def test_the_spec_schema_imports_no_simulator_or_learner():
    loaded = _imported_after("m3l.spec.schema")
    assert "pydantic" in loaded  # the check sees third-party imports at all
    assert not loaded & {"gymnasium", "stable_baselines3", "torch", "mujoco"}, sorted(loaded)


def _module_level_names(path: Path) -> set[str]:
    names = set()
    for node in ast.parse(path.read_text(), str(path)).body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        for target in targets:
            for leaf in ast.walk(target):
                if isinstance(leaf, ast.Name):
                    names.add(leaf.id)
    return names


def test_no_module_redefines_a_catalog_table():
    clashes = sorted(f"{path.relative_to(REPO)}: {name}" for path in PACKAGE.rglob("*.py")
                     if path.name != "catalog.py" for name in _module_level_names(path) & CATALOG_NAMES)
    snakefile = (REPO / "Snakefile").read_text()
    clashes += [f"Snakefile: {name}" for name in CATALOG_NAMES if re.search(rf"^{name}\s*=", snakefile, re.MULTILINE)]
    assert not clashes, "defined again outside m3l/catalog.py:\n" + "\n".join(clashes)


def _string_tuples(path: Path) -> list[tuple[str, ...]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Tuple | ast.List) and node.elts and all(
                isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
            out.append(tuple(e.value for e in node.elts))
    return out


def test_no_module_spells_out_the_task_or_condition_list():
    tables = {frozenset(catalog.TASKS), frozenset(catalog.CONDITIONS), frozenset(catalog.TABLES)}
    found = sorted(f"{path.relative_to(REPO)}: {names}" for path in PACKAGE.rglob("*.py")
                   if path.name != "catalog.py" for names in _string_tuples(path)
                   if frozenset(names) in tables)
    assert not found, "spelled out instead of read from m3l.catalog:\n" + "\n".join(found)


def test_the_condition_codes_do_not_depend_on_the_display_order():
    assert set(catalog.CONDITION_SEED_CODES) == set(catalog.CONDITIONS) == set(catalog.EVAL_CONDITIONS)
    assert catalog.CONDITIONS != catalog.EVAL_CONDITIONS  # two orders, neither of them enters a seed


def _snakefile_figure_inputs(namespace: dict):
    """The Snakefile's ``figure_inputs``, run on its own (the file is not plain Python)."""
    text = (REPO / "Snakefile").read_text()
    source = re.search(r"^def figure_inputs\(.*?(?=^\S)", text, re.MULTILINE | re.DOTALL).group(0)
    exec(compile(source, "Snakefile", "exec"), namespace)  # noqa: S102 (our own file)
    return namespace["figure_inputs"]


@pytest.mark.parametrize("name", [n for n in RESULT_FIGURES if RESULT_FIGURE_TABLES[n]])
def test_the_snakefile_declares_the_tables_each_figure_reads(name, tmp_path, monkeypatch):
    import types

    from m3l.figures import look as lf
    from m3l.figures import results as rf

    spec = parse_spec({"experiment": "e", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0]})
    read: list[str] = []
    monkeypatch.setattr(rp, "_read", lambda path: read.append(str(path)))
    for fn in ("plot_learning_curves", "plot_generalization", "plot_baselines", "plot_frame_stack",
               "save_png", "save_pdf"):
        monkeypatch.setattr(rf, fn, lambda *a, **k: None)
    monkeypatch.setattr(lf, "plot_look", lambda *a, **k: None)
    rp.make_figure(name, spec, tmp_path / "spec.yaml", "results", tmp_path / "figs")

    inputs = _snakefile_figure_inputs({"ROOT": "results", "MAIN": "e", "FS_EXP": "e", "MAE_RUN": None,
                                       "RESULT_FIGURE_TABLES": RESULT_FIGURE_TABLES})
    assert read == inputs(types.SimpleNamespace(name=name)) == [f"results/e/{t}" for t in RESULT_FIGURE_TABLES[name]]


def test_the_env_figures_are_the_catalogs():
    from m3l.figures.envs import ENV_FIGURES

    assert tuple(ENV_FIGURES) == catalog.ENV_FIGURE_NAMES
