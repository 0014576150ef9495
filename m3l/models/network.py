"""Everything the networks are built from, in one value: the model block and the switches that
shape the representation.

Training and loading both build the policy from one :class:`NetworkConfig`
(``m3l.runs.checkpoint.policy_kwargs`` makes it from a run config), and it reaches the extractor
and the MAE as a whole, so a new switch is added in one place and cannot be dropped on the way.
"""

from __future__ import annotations

import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

RecLoss = Literal["all", "masked"]


@dataclass(frozen=True)
class NetworkConfig:
    """``model``: the run config's model block as a dict (widths, depths, heads, net_arch...).

    ``policy_streams`` and ``attention`` come from the method (m3l/methods.py); ``mask_ratio``,
    ``beta_tactile`` and ``rec_loss`` from the train block (docs/fidelity.md#masking,
    docs/fidelity.md#reconstruction-loss). ``objective`` and ``extractor`` are the method's two
    replaceable parts (:class:`m3l.methods.Method`), callables or ``"module:attr"`` entry points.
    The defaults are M3L's and the release's.
    """

    model: dict[str, Any]
    policy_streams: Literal["all", "image"] = "all"
    attention: Literal["joint", "per_modality"] = "joint"
    mask_ratio: float = 0.95
    beta_tactile: float = 10.0
    rec_loss: RecLoss = "all"
    objective: Callable[..., Any] | str = "m3l.models.mae:reconstruction_objective"
    extractor: type | str = "m3l.models.policy:M3LExtractor"

    @property
    def separate_actor_critic(self) -> bool:
        """One transformer layer each for actor and critic (paper) instead of a shared one (release)."""
        return self.model.get("actor_critic_layers", "shared") == "separate"

    # The remedies for blind features at small budgets (m3l/models/remedies.py). Like
    # actor_critic_layers they live in the model block; absent, each is the paper's network.

    @property
    def feature_norm(self) -> Literal["none", "running", "reference", "reference_grad"]:
        """Pooled features standardised by running statistics (``running``: RunningNorm) or by
        reference states' under the current weights (``reference``: ReferenceNorm; with the
        gradient through them, ``reference_grad``: ReferenceGradNorm)."""
        return self.model.get("feature_norm") or "none"

    @property
    def conv_scale(self) -> float | None:
        """Init of a learned scalar on the early-conv outputs; None: no such parameter."""
        return self.model.get("conv_scale")


def resolve_part(value: Any, part: str) -> Any:
    """A method's part as an object: a callable as it is, a ``"module:attr"`` entry point imported
    (the plugin that names it was imported when its spec loaded)."""
    if not isinstance(value, str):
        return value
    try:
        return pkgutil.resolve_name(value)
    except (ImportError, AttributeError, ValueError) as err:
        raise ValueError(f"the method's {part} {value!r} cannot be imported: {err}") from err


__all__ = ["NetworkConfig", "RecLoss", "resolve_part"]
