"""Size limits of m3l/: a function over 60 lines or a module over 400 says why in its docstring.

Long code is allowed where splitting it would scatter one idea (an env's scene edits and the
reward that reads them); what is not allowed is length nobody chose. The reason is a sentence
containing "one function because" or "one module because", so a reader finds it where they
start reading.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "m3l"
MAX_FUNCTION_LINES = 60
MAX_MODULE_LINES = 400


def oversized(package: Path = PACKAGE) -> list[str]:
    out = []
    for path in sorted(package.rglob("*.py")):
        source = path.read_text()
        tree = ast.parse(source, str(path))
        rel = path.relative_to(package.parent)
        lines = len(source.splitlines())
        if lines > MAX_MODULE_LINES and "one module because" not in (ast.get_docstring(tree) or ""):
            out.append(f"{rel}: {lines} lines")
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES and "one function because" not in (ast.get_docstring(node) or ""):
                    out.append(f"{rel}:{node.lineno} {node.name}(): {length} lines")
    return out


def test_the_check_sees_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "long.py").write_text(f'"""A module."""\n\n\ndef f():\n{body}\n')
    assert oversized(tmp_path) == [f"{tmp_path.name}/long.py:4 f(): 61 lines"]
    (tmp_path / "long.py").write_text(f'"""A module."""\n\n\ndef f():\n    """It is one function because x."""\n{body}\n')
    assert oversized(tmp_path) == []


def test_no_unexplained_long_code() -> None:
    found = oversized()
    assert not found, ("functions over 60 lines or modules over 400 in m3l/ without a reason "
                       "('one function because ...' / 'one module because ...' in the docstring): "
                       "split them, or say why not:\n" + "\n".join(found))
