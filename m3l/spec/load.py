"""Experiment specs: what to run (tasks x methods x seeds) and with which hyper-parameters.

Defaults are the paper's (Table 1) completed by the release's
(docs/fidelity.md#hyper-parameters). A spec is resolved into one :class:`RunConfig` per run; that
resolved config is what a run directory is bound to, so it holds only what changes training.
Evaluation and cluster settings belong in their own sub-models of :class:`Spec` (a later
``eval:`` / ``slurm:`` block) and never enter RunConfig.

Precedence, lowest first: schema defaults < built-in per-task defaults (door's 4800-step rollout,
hand's n = 16 representation steps) < the spec's ``train``/``model``/``env`` keys it sets
explicitly < the spec's ``task_overrides[task]`` < the run's ``variants[name]`` < the command
line's ``KEY=VALUE`` overrides. A command-line ``model.feature_norm=reference`` therefore reaches the
runs of a variant that sets ``model.feature_norm`` too: the command line is the last word, or the
value typed would be dropped for those runs without a word.

``variants`` adds a swept axis to the grid (the frame-stack ablation: ``k1: {train:
{frame_stack: 1}}``): every task x method x variant x seed is a run, in
``results/<experiment>/<task>/<method>/<variant>/seed<k>``. Without variants nothing changes
(run ids, directories and config hashes are those of a variant-free spec).

``include: base.yaml`` (or a list) merges other spec files under this one, paths relative to the
including file: mappings merge key by key, everything else (lists included) is replaced, and
``null`` resets a key to its default.

The schema classes (:class:`Spec`, :class:`RunConfig`, the ``eval:``, ``slurm:`` and ``report:``
blocks) live in :mod:`m3l.spec.schema`; this module reads spec files into them.
"""

from __future__ import annotations

import argparse
import difflib
import re
from pathlib import Path
from typing import Any, get_args

import yaml
from pydantic import BaseModel, ValidationError

from m3l.spec.schema import RunConfig, Spec, SpecError, TaskOverride


class _Loader(yaml.SafeLoader):
    pass


# YAML 1.1 (PyYAML) reads 1e-4 and 3e6 as strings; every config writer expects numbers.
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(path: str | Path) -> Any:
    with open(path) as f:
        return yaml.load(f, Loader=_Loader)


def parse_spec(data: Any, source: str = "spec", spec_dir: str | Path | None = None) -> Spec:
    """The validated spec; its plugins are imported first, file paths relative to ``spec_dir``."""
    if not isinstance(data, dict):
        raise SpecError(f"{source}: a spec must be a mapping, got {type(data).__name__}")
    try:
        return Spec.model_validate(data, context={"spec_dir": spec_dir})
    except ValidationError as err:
        raise SpecError(f"{source}: {_messages_top(err)}") from None


def _messages_top(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg += _closest_field(e["loc"])
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def _closest_field(loc: tuple[Any, ...]) -> str:
    """'; did you mean train.total_steps?' for a misspelt key, found by walking the schema."""
    model: Any = Spec
    for key in loc[:-1]:
        field = model.model_fields.get(str(key)) if isinstance(model, type) and issubclass(model, BaseModel) else None
        annotation = getattr(field, "annotation", None)
        model = next((a for a in (annotation, *get_args(annotation))
                      if isinstance(a, type) and issubclass(a, BaseModel)), None)
        if model is None:
            return ""
    match = difflib.get_close_matches(str(loc[-1]), list(model.model_fields), n=1)
    prefix = ".".join(str(k) for k in loc[:-1])
    return f"; did you mean {prefix + '.' if prefix else ''}{match[0]}?" if match else ""


def _merge(base: Any, over: Any) -> Any:
    """``over`` on top of ``base``: mappings merge recursively, anything else replaces."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for key, value in over.items():
            out[key] = _merge(base[key], value) if key in base else value
        return out
    return over


def _drop_nulls(data: Any) -> Any:
    """``key: null`` in an including file means "back to the default": drop it after merging."""
    if isinstance(data, dict):
        return {k: _drop_nulls(v) for k, v in data.items() if v is not None}
    return data


def load_with_includes(path: str | Path, _chain: tuple[Path, ...] = ()) -> Any:
    """The YAML at ``path`` with its ``include:`` files merged underneath (recursively)."""
    path = Path(path)
    if not path.is_file():
        via = f" (included from {_chain[-1]})" if _chain else ""
        raise SpecError(f"spec file {path} does not exist{via}")
    if path.resolve() in _chain:
        raise SpecError(f"{path}: include cycle {' -> '.join(map(str, (*_chain, path.resolve())))}")
    try:
        data = load_yaml(path)
    except yaml.YAMLError as err:
        raise SpecError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict) or "include" not in data:
        return data
    includes = data.pop("include")
    includes = [includes] if isinstance(includes, str) else includes
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        raise SpecError(f"{path}: include must be a file name or a list of them, got {includes!r}")
    merged: Any = {}
    for name in includes:
        base = load_with_includes(path.parent / name, (*_chain, path.resolve()))
        if not isinstance(base, dict):
            raise SpecError(f"{path.parent / name}: an included spec must be a mapping")
        merged = _merge(merged, base)
    return _merge(merged, data)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``train.total_steps=1000`` -> (["train", "total_steps"], 1000); values are YAML (``[0]``,
    ``1e-4``, ``null``, ``cpu``), read by the same loader as spec files."""
    key, sep, value = text.partition("=")
    path = key.strip().split(".")
    if not sep or not all(path):
        raise SpecError(f"override {text!r}: write KEY=VALUE with a dotted key, e.g. train.total_steps=1000")
    try:
        return path, yaml.load(value, Loader=_Loader)
    except yaml.YAMLError as err:
        raise SpecError(f"override {text!r}: the value is not valid YAML: {err}") from None


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """The spec's mapping with command-line overrides set on top (last one wins), before the
    schema validates it: an override is checked exactly as the same key in the file would be.
    A run-config key (``train.``/``model.``/``env.``) is also set in every task override and
    variant that sets it, which would otherwise outrank the command line."""
    data = dict(data)  # each mapping on an override's path is copied below; the caller's stays intact
    for text in overrides:
        path, value = parse_override(text)
        _set_path(data, path, value, text)
        if path[0] in TaskOverride.model_fields:
            for section in ("task_overrides", "variants"):
                entries = data.get(section)
                if isinstance(entries, dict):
                    data[section] = {name: _replace_if_set(entry, path, value)
                                     for name, entry in entries.items()}
    return data


def _set_path(data: dict[str, Any], path: list[str], value: Any, text: str) -> None:
    """``data[path[0]]...[path[-1]] = value``, copying each mapping on the way; a mapping value
    merges into the mapping there key by key, as an including file's would."""
    node = data
    for depth, key in enumerate(path[:-1]):
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            where = ".".join(path[: depth + 1])
            raise SpecError(f"override {text!r}: {where} is {child!r}, not a mapping of keys")
        node[key] = child = dict(child)
        node = child
    node[path[-1]] = _merge(node.get(path[-1]), value)


def _replace_if_set(entry: Any, path: list[str], value: Any) -> Any:
    """``entry`` with ``value`` at ``path`` if ``entry`` sets that key, else ``entry`` itself. A
    mapping value goes in key by key: only the keys the entry sets are its to lose."""
    if isinstance(value, dict):
        for key, item in value.items():
            entry = _replace_if_set(entry, [*path, key], item)
        return entry
    node = entry
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return entry
        node = node[key]
    entry = dict(entry)
    _set_path(entry, path, value, "")
    return entry


OVERRIDES_HELP = ("KEY=VALUE changes to the spec, dotted keys, YAML values, validated like the file "
                  "(e.g. train.total_steps=1000 seeds=[0] train.device=cpu), over the spec's task_overrides "
                  "and variants too; recorded in each run's config.yaml")


def add_spec_arguments(parser: argparse.ArgumentParser) -> None:
    """The spec file and its command-line overrides, the same for every command that reads a spec
    (parse with ``parser.parse_intermixed_args`` so that overrides may follow options)."""
    parser.add_argument("spec", type=Path, help="the experiment spec (YAML), e.g. experiments/smoke.yaml")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help=OVERRIDES_HELP)


def load_spec(path: str | Path, overrides: list[str] | None = None) -> Spec:
    """The spec at ``path`` with its includes, then ``overrides`` (``KEY=VALUE``) on top."""
    data = load_with_includes(path)
    if overrides:
        if not isinstance(data, dict):
            raise SpecError(f"{path}: a spec must be a mapping, got {type(data).__name__}")
        data = apply_overrides(data, overrides)
    source = f"{path} (with {' '.join(overrides)})" if overrides else str(path)
    return parse_spec(_drop_nulls(data), source, Path(path).parent)


def diff_configs(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two resolved configs differ (missing keys count as differences)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new), key=str):
            path = f"{prefix}.{key}" if prefix else str(key)
            if key not in old or key not in new:
                out.append(path)
            else:
                out += diff_configs(old[key], new[key], path)
        return out
    return [] if old == new else [prefix or "<root>"]


def select(runs: list[RunConfig], wanted: list[str] | None) -> list[RunConfig]:
    """The runs named by ``--run`` (all when none is named); an unknown id is a SpecError."""
    if not wanted:
        return runs
    ids = {r.run_id: r for r in runs}
    unknown = [w for w in wanted if w not in ids]
    if unknown:
        raise SpecError(f"--run {unknown} not in this spec; its runs are: {sorted(ids)}")
    return [ids[w] for w in wanted]
