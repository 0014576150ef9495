"""The paper's compared methods (section 6.1) as named presets of four switches.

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

from dataclasses import asdict, dataclass
from typing import Literal


@dataclass(frozen=True)
class Method:
    name: str
    state_type: Literal["vision_and_touch", "vision"]  # what the env produces
    reconstruction: bool  # is L_rep optimised at all
    policy_streams: Literal["all", "image"]  # which tokens the policy encodes
    attention: Literal["joint", "per_modality"]  # may image and touch tokens attend to each other

    def to_dict(self) -> dict:
        return asdict(self)


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("m3l", "vision_and_touch", True, "all", "joint"),
        Method("m3l_vision_policy", "vision_and_touch", True, "image", "joint"),
        Method("sequential", "vision_and_touch", True, "all", "per_modality"),
        Method("vision_only", "vision", True, "all", "joint"),
        Method("end_to_end", "vision_and_touch", False, "all", "joint"),
    )
}


def get_method(name: str) -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose one of {sorted(METHODS)}") from None
