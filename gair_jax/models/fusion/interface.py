"""What a fusion plug-in declares: `Fusion` (its module, configs, stride, auxiliary losses) and `AgentTargets`.

The module is constructed as ``module(config, frozen_bn, name="fusion")`` with
its ``model.fusion`` section and called as ``(features (B, N, H, W, C),
agent_mask (B, N) bool, pairwise_theta (B, N, N, 2, 3), agent_kind (B, N),
train)``: every agent's BEV features in its own frame (agent 0 the ego),
``pairwise_theta[:, i, j]`` the affine grid of agent ``j``'s map in agent ``i``'s
frame (`gair_jax.models.warp.pairwise_affine`), ``agent_kind`` 0 vehicle / 1 UAV.
It returns ``(fused (B, H / s, W / s, C_out), aux)`` in the ego frame with
``s = output_stride(config)`` and ``aux`` a dict of named extra outputs, merged
into the model's output dict (so their names must not clash with the head's:
``cls_logits``, ``reg``, ``dir_logits``, ``depth_logits``, ``offset``).
BatchNorms run on running averages when ``frozen_bn`` or ``not train``.

An auxiliary loss is called in the training loss as
``loss(out, agent_targets, fusion_config, loss_config) -> {term name: weighted
scalar}`` with ``out`` the model's output dict (``aux`` included); its terms are
added to the total beside the detection terms.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import dataclasses

import flax.linen as nn
import flax.struct
import jax
import ml_collections

AuxLoss = Callable[["dict", "AgentTargets", ml_collections.ConfigDict, ml_collections.ConfigDict], Mapping]


@flax.struct.dataclass
class AgentTargets:
  """Each agent's anchor targets of its own boxes, in its own frame, for per-agent heads (a pytree).

  Attributes:
    targets: `gair_jax.models.anchors.assign_targets` per agent: ``labels (B, N, Hf, Wf, A)``
      int in {1, 0, -1}, ``reg_targets (B, N, Hf, Wf, A, 7)``, ``dir_targets (B, N, Hf, Wf, A)``;
      agents ordered as the fusion's inputs (vehicles first).
    mask: ``(B, N)`` the batch's agent masks (absent agents' targets are padding).
  """

  targets: Mapping[str, jax.Array]
  mask: jax.Array


@dataclasses.dataclass(frozen=True)
class Fusion:
  """A fusion method as the registry (`gair_jax.models.fusion.get`) hands it out.

  Attributes:
    name: the ``model.fusion.name`` that picks it.
    module: the flax module class (interface in this module's docstring).
    default_config: ``(variant, num_anchors, num_dir_bins) -> ConfigDict``, the
      ``model.fusion`` section of config variant ``full`` / ``small`` / ``tiny``
      (``name`` included) for a head of ``num_anchors`` anchors per cell and
      ``num_dir_bins`` direction bins; raises ValueError for another variant.
    output_stride: ``config -> s``, input cells per fused cell.
    aux_losses: the losses of its auxiliary outputs (`AuxLoss`); () if none.
  """

  name: str
  module: type[nn.Module]
  default_config: Callable[..., ml_collections.ConfigDict]
  output_stride: Callable[[ml_collections.ConfigDict], int]
  aux_losses: Sequence[AuxLoss] = ()


VARIANTS = ("full", "small", "tiny")


def check_variant(name: str, variant: str) -> None:
  """Raises ValueError naming fusion ``name`` unless ``variant`` is one of VARIANTS."""
  if variant not in VARIANTS:
    raise ValueError(f"fusion {name!r}: unknown config variant {variant!r}; expected one of {VARIANTS}")
