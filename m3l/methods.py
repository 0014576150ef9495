"""The paper's compared methods (section 6.1), registered through :func:`register_method`, the
call a plugin's method makes too (docs/extending.md).

``sequential`` is not in the release. Our reading of "an M3L architecture trained independently
for the different modalities in sequence. At each MAE training iteration, we first propagate the
gradient for vision and then for touch. In this way, visual features cannot attend tactile features
and vice versa":

* The MAE runs twice per minibatch: once on the image tokens alone (loss MSE_pixels), once on the
  tactile tokens alone (both sensors together, loss beta_T * MSE_taxels). Encoder and decoder are
  shared between the two passes but never see both modalities in one attention call.
* Both gradients (vision first, then touch) accumulate with the PPO gradient into the one optimizer
  step of M3L. Summing is what "propagate the gradient ... then" gives if the optimizer steps once
  per iteration, and it keeps the number of updates and the loss scale identical to M3L, so the
  only difference to M3L is the absence of cross-modal attention.
* The policy's encoder also runs per modality (image tokens, then tactile tokens) and concatenates
  the two outputs, so the *representation* has no cross-modal attention either. The policy's own
  transformer layer, which belongs to the actor/critic and not to the representation, then sees
  all tokens: without it the tactile and visual streams would only meet in the mean pool.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

from m3l.catalog import PLUGIN_LOADING, RegistrationError

RECONSTRUCTION = "m3l.models.mae:reconstruction_objective"
"""The paper's representation objective (the MAE's masked reconstruction), as an entry point."""

M3L_EXTRACTOR = "m3l.models.policy:M3LExtractor"
"""The paper's policy features extractor (encoder -> transformer layer -> mean pool)."""

_CHOICES = {"state_type": ("vision_and_touch", "vision"), "policy_streams": ("all", "image"),
            "attention": ("joint", "per_modality")}


@dataclass(frozen=True)
class Method:
    """A compared method: four switches and two replaceable parts.

    ``objective`` builds the representation objective L_rep: ``(encoder, network) -> nn.Module``
    whose ``forward(inputs, tokens=None, generator=None)`` returns ``(loss, logs)`` and which keeps
    the encoder it was given as ``.encoder`` (docs/extending.md#a-representation-objective).
    ``extractor`` is the policy's features extractor class, sb3's ``features_extractor_class``: a
    subclass of ``M3LExtractor`` built as ``(observation_space, network)``. Either is a callable or
    a ``"module:attr"`` entry point (gymnasium's form), imported when the policy is built, so that
    naming a method imports no torch. ``reconstruction`` says whether L_rep is optimised at all
    (the name is the paper's, whose only objective is reconstruction).
    """

    name: str
    state_type: Literal["vision_and_touch", "vision"]  # what the env produces
    reconstruction: bool  # is L_rep optimised at all
    policy_streams: Literal["all", "image"]  # which tokens the policy encodes
    attention: Literal["joint", "per_modality"]  # may image and touch tokens attend to each other
    objective: Callable[..., Any] | str = RECONSTRUCTION
    extractor: type | str = M3L_EXTRACTOR

    def __post_init__(self) -> None:
        where = f"method {self.name!r}"
        if not isinstance(self.name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", self.name):
            raise RegistrationError(f"method name {self.name!r}: it becomes a directory of results/; "
                                    "use letters, digits, _ . -")
        for key, allowed in _CHOICES.items():
            if getattr(self, key) not in allowed:
                raise RegistrationError(f"{where}: {key}={getattr(self, key)!r}; choose one of {list(allowed)}")
        if not isinstance(self.reconstruction, bool):
            raise RegistrationError(f"{where}: reconstruction= must be True or False")
        for part, example in (("objective", RECONSTRUCTION), ("extractor", M3L_EXTRACTOR)):
            value = getattr(self, part)
            if value is None or not (callable(value) or (isinstance(value, str) and ":" in value)):
                raise RegistrationError(f"{where}: its {part} is missing or not a callable: give a callable "
                                        f"or a 'module:attr' entry point (the paper's: {example!r})")

    def to_dict(self) -> dict:
        """The four switches (and the parts, as entry points), as a run's description shows them."""
        out = asdict(self)
        for part in ("objective", "extractor"):
            value = out[part]
            out[part] = value if isinstance(value, str) else f"{value.__module__}:{value.__qualname__}"
        return out


METHODS: dict[str, Method] = {}
"""Every method a spec may name, in the order tables and figures list them."""


def register_method(method: Method) -> Method:
    """Add ``method`` under its name, as :func:`m3l.catalog.register_task` adds a task; a name is
    registered once (a second registration is an error naming both registrants)."""
    if not isinstance(method, Method):
        raise RegistrationError(f"register_method takes an m3l.methods.Method, got {type(method).__name__}")
    if method.name in METHODS:
        first = ORIGINS.get(method.name) or "the harness"
        raise RegistrationError(f"method {method.name!r} is registered twice (first by {first}, again by "
                                f"{PLUGIN_LOADING[-1] if PLUGIN_LOADING else 'the harness'}): give it another name")
    METHODS[method.name] = method
    ORIGINS[method.name] = PLUGIN_LOADING[-1] if PLUGIN_LOADING else None
    return method


ORIGINS: dict[str, str | None] = {}
"""Method name -> the plugin that registered it (None: the harness), as ``TaskEntry.origin`` is
for a task: errors name who registered a name first, and a plugin's methods are tried before
any run starts (m3l.runs.preflight)."""


for _method in (
    Method("m3l", "vision_and_touch", True, "all", "joint"),
    Method("m3l_vision_policy", "vision_and_touch", True, "image", "joint"),
    Method("sequential", "vision_and_touch", True, "all", "per_modality"),
    Method("vision_only", "vision", True, "all", "joint"),
    Method("end_to_end", "vision_and_touch", False, "all", "joint"),
):
    register_method(_method)


def get_method(name: str) -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose one of {sorted(METHODS)}") from None
