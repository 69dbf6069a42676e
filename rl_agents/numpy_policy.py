"""A trained SB3 actor evaluated in numpy: :func:`numpy_policy`, the deterministic action at a
fifteenth of ``model.predict``'s cost per call.

At batch 1, SB3's ``predict`` spends ~0.4 ms per call in torch's dispatch, tensor conversion and its
own checks around three small matrix products that take ~25 us in numpy (256x256 actor); the boat and the comparison
with the planner call it one observation at a time at 10 Hz. Exporting to ONNX would need onnx and
onnxruntime for the same three products, so the weights are read into numpy here instead. Only what
the deterministic action needs is evaluated, layer by layer as SB3 builds it:

* SAC, TQC: ``tanh(mu(latent_pi(obs)))`` (the squashed Gaussian's mode), then scaled to the action space;
* TD3: ``mu(obs)`` (its last layer is a tanh), then scaled;
* PPO: ``action_net(policy_net(obs))`` (the Gaussian's mean), then clipped to the action space, as
  SB3's ``predict`` does for an unsquashed policy.

A policy outside these shapes (a CNN or dict extractor, gSDE, a layer other than Linear, ReLU, Tanh
and Identity) gives ``None``, and the caller keeps SB3's own ``predict``. The tests compare the two.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["NumpyActor", "numpy_policy"]

_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "ReLU": lambda x: np.maximum(x, np.float32(0.0)),
    "Tanh": np.tanh,
    "Identity": lambda x: x,
}
Layer = tuple[np.ndarray, np.ndarray] | str
"""A linear layer as (W^T, b), or an activation by its torch name."""


def _layers(module: Any) -> list[Layer] | None:
    """The layers of a torch Linear, or a Sequential of Linear, ReLU, Tanh and Identity modules;
    ``None`` for anything else."""
    import torch.nn as nn

    modules = list(module) if isinstance(module, nn.Sequential) else [module]
    out: list[Layer] = []
    for m in modules:
        if isinstance(m, nn.Linear):
            w = m.weight.detach().cpu().numpy().astype(np.float32).T.copy()
            b = (m.bias.detach().cpu().numpy().astype(np.float32) if m.bias is not None
                 else np.zeros(w.shape[1], np.float32))
            out.append((w, b))
        elif type(m) in (nn.ReLU, nn.Tanh, nn.Identity):
            out.append(type(m).__name__)
        else:
            return None
    return out


class NumpyActor:
    """A deterministic MLP actor in numpy (plain arrays: it pickles into worker processes).

    :param layers: the network, input first
    :param low, high: the action space's bounds
    :param squash: the network's output lies in [-1, 1] and is scaled to [low, high] (SAC, TD3, TQC);
        otherwise it is clipped to them (PPO)
    """

    def __init__(self, layers: list[Layer], low: np.ndarray, high: np.ndarray, squash: bool) -> None:
        self.layers = layers
        self.low = np.asarray(low, dtype=np.float32)
        self.high = np.asarray(high, dtype=np.float32)
        self.squash = bool(squash)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (n, *action shape), float32, for observations (n, *observation shape)."""
        x = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        for layer in self.layers:
            x = x @ layer[0] + layer[1] if isinstance(layer, tuple) else _ACTIVATIONS[layer](x)
        if self.squash:  # SB3's unscale_action: [-1, 1] -> [low, high]
            x = self.low + np.float32(0.5) * (x + np.float32(1.0)) * (self.high - self.low)
        else:
            x = np.clip(x, self.low, self.high)
        return x.astype(np.float32).reshape((len(obs),) + self.low.shape)


def numpy_policy(model: Any) -> NumpyActor | None:
    """The deterministic action of an SB3 SAC, TD3, TQC or PPO model (or its policy) in numpy, or ``None``.

    The actor takes observations of shape (n, *observation_space.shape), already normalised as
    ``model.predict`` takes them, and returns what ``model.predict(obs, deterministic=True)[0]``
    returns, to float32 rounding (the same products, summed in another order). The weights are copied:
    later training of ``model`` does not reach it.
    """
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import FlattenExtractor

    policy = getattr(model, "policy", model)
    space = getattr(policy, "action_space", None)
    actor = getattr(policy, "actor", None)
    if (not isinstance(space, spaces.Box) or not np.all(np.isfinite(space.low)) or not np.all(np.isfinite(space.high))
            or getattr(policy, "use_sde", False) or getattr(actor, "use_sde", False)):
        return None
    if actor is not None:  # SAC, TQC (latent_pi + mu, squashed Gaussian) or TD3 (mu ends in tanh)
        if not isinstance(actor.features_extractor, FlattenExtractor):
            return None
        if hasattr(actor, "latent_pi"):
            latent, mu = _layers(actor.latent_pi), _layers(actor.mu)
            layers = None if latent is None or mu is None else latent + mu + ["Tanh"]
        else:
            layers = _layers(actor.mu)
        squash = True
    elif hasattr(policy, "mlp_extractor") and hasattr(policy, "action_net"):  # PPO, A2C
        if not isinstance(getattr(policy, "pi_features_extractor", policy.features_extractor), FlattenExtractor):
            return None
        latent, head = _layers(policy.mlp_extractor.policy_net), _layers(policy.action_net)
        layers = None if latent is None or head is None else latent + head
        squash = bool(policy.squash_output)
    else:
        return None
    return None if layers is None else NumpyActor(layers, space.low, space.high, squash)
