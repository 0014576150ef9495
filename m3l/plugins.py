"""Plugins: a user's own tasks and methods, imported because a spec names them.

A spec's ``plugins:`` list names Python modules, as rl-baselines3-zoo's ``--gym-packages`` does:
an import path (``my_project.tactile_press``, importable where the command runs) or a file path
(``plugins/press.py``, relative to the spec file). Importing one runs its
:func:`m3l.catalog.register_task` and :func:`m3l.methods.register_method` calls. The spec loads
them before it checks its task and method names, so every command that reads a spec (``m3l.run``
and its dry-run, ``m3l.evaluate``, ``m3l.report``, the Snakefile) has them before anything else,
and the places that start another Python process (env workers, SLURM jobs) load them there from
:class:`Plugin` records (docs/extending.md#where-plugins-are-imported).

A plugin's identity is the hash of its source (every ``.py`` file of a package): it enters each
run's config (``RunConfig.plugins``), so editing a plugin makes its runs stale as editing the spec
does. A spec without plugins has no such key, and its runs keep their hashes.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from m3l.catalog import PLUGIN_LOADING, TASK_TABLE, TASK_TITLES
from m3l.methods import METHODS, ORIGINS


class PluginError(ValueError):
    """A plugin that cannot be used: the message is the one-line diagnosis and its fix."""


@dataclass(frozen=True)
class Plugin:
    """One imported plugin: what the spec wrote, where it was found, and its source hash."""

    name: str
    location: str  # an import path, or a file's absolute path
    digest: str

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


_LOADED: dict[str, tuple[str, ModuleType]] = {}  # location -> (source hash, module): imported once
_RECORDS: set[Plugin] = set()  # every (name, location, hash) a spec or a parent process named


def is_file(name: str) -> bool:
    """A file path (``press.py``, ``plugins/press.py``) rather than an import path."""
    return name.endswith(".py") or "/" in name or "\\" in name


def source_digest(module: ModuleType) -> str:
    """sha256 (16 hex digits) of the module's source: every .py file under a package, by path."""
    path = Path(module.__file__ or "")
    files = sorted(path.parent.rglob("*.py")) if hasattr(module, "__path__") else [path]
    digest = hashlib.sha256()
    for file in files:
        digest.update(file.relative_to(path.parent).as_posix().encode() + b"\0" + file.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def load(names: Iterable[str], base: str | Path | None = None) -> dict[str, str]:
    """Import each plugin (once per process); returns ``{name: source hash}`` for RunConfig.plugins.

    ``base`` is the directory file paths are relative to (the spec's). Raises :class:`PluginError`
    after printing the plugin's own traceback, when it has one, to stderr.
    """
    names = list(names)
    if len(set(names)) != len(names):
        raise PluginError(f"duplicate entries in {names}")
    return {name: load_one(name, base).digest for name in names}


def load_one(name: str, base: str | Path | None = None) -> Plugin:
    if not isinstance(name, str) or not name.strip():
        raise PluginError(f"{name!r} is not a module: write an import path or a .py file path")
    return _load(name, str((Path(base or ".") / name).resolve()) if is_file(name) else name)


def _load(name: str, location: str) -> Plugin:
    if location not in _LOADED:
        module = _import(name, location)
        _LOADED[location] = (source_digest(module), module)
    plugin = Plugin(name, location, _LOADED[location][0])
    _RECORDS.add(plugin)
    return plugin


def _import(name: str, location: str) -> ModuleType:
    """The module, its registrations made under its name; on failure its traceback, then ours."""
    if is_file(name) and not Path(location).is_file():
        raise PluginError(f"{name!r}: no such file {location} (a file path is relative to the spec file)")
    before = (set(TASK_TABLE), set(METHODS))
    PLUGIN_LOADING.append(name)
    try:
        return _import_file(location) if is_file(name) else importlib.import_module(location)
    except ModuleNotFoundError as err:
        _roll_back(*before)
        if err.name is not None and (location == err.name or location.startswith(err.name + ".")):
            raise PluginError(f"no module named {location!r} on this Python's path: install your "
                              "project (pip install -e .), run from its directory, or name the file "
                              f"(e.g. {location.replace('.', '/')}.py)") from None
        raise _failed(name, err) from None
    except Exception as err:  # noqa: BLE001 (whatever a plugin raises, the user gets its traceback once)
        _roll_back(*before)
        raise _failed(name, err) from None
    finally:
        PLUGIN_LOADING.pop()


def _import_file(path: str) -> ModuleType:
    """A .py file as a module under a name of its own (its stem and its path's hash), so that two
    plugins of the same file name never collide; pickled by value (cloudpickle), so that env
    workers and jobs, where the name is not importable, can unpickle what it defines
    (docs/pitfalls.md#plugins-in-other-processes)."""
    stem = Path(path).stem
    module_name = f"m3l_plugin_{stem}_{hashlib.sha256(path.encode()).hexdigest()[:8]}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(module_name, None)
        raise
    import cloudpickle  # noqa: PLC0415 (sb3's and submitit's pickler; only plugins need it here)

    cloudpickle.register_pickle_by_value(module)
    return module


def _failed(name: str, err: BaseException) -> PluginError:
    traceback.print_exception(err, file=sys.stderr)
    return PluginError(f"{name!r} failed to import ({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}); "
                       "its traceback is above: fix it, or take it out of the spec's plugins list")


def _roll_back(tasks: set[str], methods: set[str]) -> None:
    """Forget what a failed plugin registered before it failed (a process that carries on, such as
    a test session or a notebook, must not keep half a plugin)."""
    for name in set(TASK_TABLE) - tasks:
        del TASK_TABLE[name]
        TASK_TITLES.pop(name, None)
    for name in set(METHODS) - methods:
        del METHODS[name]
        ORIGINS.pop(name, None)


def loaded(identities: dict[str, str] | None) -> list[Plugin]:
    """The imported plugins a run config names (``{name: hash}``), to hand to another process."""
    out = []
    for name, digest in (identities or {}).items():
        match = sorted(p for p in _RECORDS if p.name == name and p.digest == digest)
        if not match:
            raise PluginError(f"plugin {name!r} (source {digest}) is named by the run config but was not imported "
                              "in this process: load the run's spec (m3l.spec.load.load_spec) first")
        out.append(match[0])
    return out


def ensure(plugins: Sequence[Plugin | dict[str, Any]]) -> None:
    """Import ``plugins`` in this process (an env worker, a SLURM job) and check that each is the
    source its run was configured with."""
    for item in plugins:
        plugin = item if isinstance(item, Plugin) else Plugin(**item)
        got = _load(plugin.name, plugin.location)
        if got.digest != plugin.digest:
            raise PluginError(f"plugin {plugin.name!r} changed since its run was configured (source "
                              f"{plugin.digest}, now {got.digest}): rerun the command, which sees the run as stale")


__all__ = ["Plugin", "PluginError", "ensure", "is_file", "load", "load_one", "loaded", "source_digest"]
