"""The torch device a spec asks for, checked before anything is built, and a record of it.

sb3 (and torch's own ``device=`` arguments) quietly fall back to the CPU when CUDA is asked for
and absent: a job that landed on a CPU-only torch build would train for weeks at a fraction of
the speed and still record ``device: cuda``. A device named in a spec is therefore a promise:
:func:`resolve_device` turns it into the device used or raises :class:`DeviceError` naming the
field and the fix. ``auto`` (CUDA when visible, else CPU) is the only name that may choose, and
:func:`describe_device` says what it chose, for the start-up line and the run's records.
"""

from __future__ import annotations

from typing import Any

import torch


class DeviceError(ValueError):
    """A device the spec names is not available on this machine (or is not a device name)."""


def _build(version: str, cuda: str | None) -> str:
    return f"torch {version} ({'CUDA ' + cuda if cuda else 'CPU-only build'})"


def _torch_build() -> str:
    return _build(torch.__version__, torch.version.cuda)


def resolve_device(requested: str, field: str = "train.device") -> torch.device:
    """The device to use for ``requested``; ``field`` is the spec field named in errors."""
    if requested == "auto":
        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(requested)
    except (RuntimeError, TypeError) as err:
        raise DeviceError(f"{field}: {requested!r} is not a torch device name ({err}); use auto, cpu, "
                          "cuda or cuda:N") from err
    fix = f"set {field}: cpu (or auto) in the spec"
    if device.type == "cuda":
        if not torch.cuda.is_available():
            if torch.version.cuda:
                why = f"no CUDA device is visible to torch {torch.__version__} (CUDA {torch.version.cuda})"
                remedy = "run where a GPU is visible (the job's GPU request, CUDA_VISIBLE_DEVICES)"
            else:
                why = f"torch {torch.__version__} here is a CPU-only build"
                remedy = "install a CUDA build of torch"
            raise DeviceError(f"{field} is {requested!r} but {why}. Fix: {remedy}, or {fix}")
        index = device.index or 0
        if index >= torch.cuda.device_count():
            raise DeviceError(f"{field} is {requested!r} but only {torch.cuda.device_count()} CUDA device(s) "
                              f"are visible. Fix: name one of them, or {fix}")
        return torch.device("cuda", index)
    if device.type == "cpu":
        return torch.device("cpu")
    backend = getattr(torch.backends, device.type, None) or getattr(torch, device.type, None)
    if backend is None or not getattr(backend, "is_available", lambda: False)():
        raise DeviceError(f"{field} is {requested!r} but no {device.type} device is available here "
                          f"({_torch_build()}). Fix: {fix}")
    return device


def describe_device(device: torch.device, requested: str, precision: str) -> dict[str, Any]:
    """What config.yaml and eval.json record about the device a stage really ran on."""
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else None
    return {"device": str(device), "name": name, "requested": requested, "torch": str(torch.__version__),
            "cuda_build": torch.version.cuda, "threads": torch.get_num_threads(), "precision": precision}


def startup_line(what: str, info: dict[str, Any], field: str) -> str:
    """One line, printed before a stage starts, that says where it runs and at what precision."""
    where = info["device"] + (f" ({info['name']})" if info["name"] else "")
    chose = (f"{field}: auto, " + ("CUDA visible" if info["device"].startswith("cuda") else "no CUDA device visible")
             if info["requested"] == "auto" else f"{field}: {info['requested']}")
    threads = info["threads"]
    return (f"{what} on {where} [{chose}]; {_build(info['torch'], info['cuda_build'])}, "
            f"{threads} CPU thread{'s' if threads != 1 else ''}, precision {info['precision']}")
