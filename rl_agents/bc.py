"""Warm start by behaviour cloning: a teacher (the paper's planner) drives, the policy learns to imitate.

A teacher is any ``teacher(obs) -> action`` callable (normalised action in [-1, 1]); if it has a
``reset()`` method it is called at the start of every episode (the planner keeps per-episode state).
:func:`mpc_teacher` wraps :class:`mpc_agent.MPCAgent`. :func:`collect_demonstrations` runs it on the raw
10 Hz env (a planner re-solving every step is what it was built for); :func:`pretrain` regresses the
policy's deterministic action onto the teacher's (mean squared error) for any SB3 algorithm here, on
observations normalised as the training env will normalise them.

Only the policy (actor) is cloned. The critics of SAC/TD3/TQC start untrained and their first updates
pull the actor away from the clone; SB3 also fills the first ``learning_starts`` steps with uniformly
random actions whatever the policy. Both argue for a small ``learning_starts`` and a moderate actor
learning rate after a warm start; PPO keeps the clone as its starting policy directly.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym
import numpy as np

__all__ = ["Teacher", "Demonstrations", "collect_demonstrations", "mpc_teacher", "pretrain"]

Teacher = Callable[[np.ndarray], np.ndarray]


@dataclass
class Demonstrations:
    """Teacher (observation, action) pairs; ``successes`` holds each collected episode's outcome."""

    observations: np.ndarray
    actions: np.ndarray
    successes: list[bool] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write an ``.npz`` file (arrays ``observations``, ``actions``, ``successes``)."""
        tmp = f"{os.fspath(path)}.tmp-{os.getpid()}.npz"
        np.savez_compressed(tmp, observations=self.observations, actions=self.actions,
                            successes=np.asarray(self.successes, dtype=bool))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "Demonstrations":
        """Read a file written by :meth:`save`."""
        try:
            with np.load(path) as data:
                obs, act = data["observations"], data["actions"]
                successes = [bool(s) for s in data["successes"]]
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"cannot read demonstrations from {path}: {exc}") from None
        if obs.ndim != 2 or act.ndim != 2 or obs.shape[0] != act.shape[0]:
            raise ValueError(f"{path}: observations {obs.shape} and actions {act.shape} do not pair up")
        return cls(obs.astype(np.float32), act.astype(np.float32), successes)


def collect_demonstrations(env: gym.Env, teacher: Teacher, n_episodes: int, seed: int = 0,
                           only_successful: bool = False, options: dict[str, Any] | None = None) -> Demonstrations:
    """Run ``teacher`` for ``n_episodes`` episodes (seeds ``seed, seed + 1, ...``) and keep its pairs.

    :param env: a single (not vectorised) ``TrailerLoading-v0``, without action repeat
    :param only_successful: keep only the episodes that loaded the boat (a failing teacher teaches failing)
    """
    if int(n_episodes) < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes!r}")
    reset = getattr(teacher, "reset", None)
    observations: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    successes: list[bool] = []
    for episode in range(int(n_episodes)):
        obs, info = env.reset(seed=seed + episode, options=options)
        if callable(reset):
            reset()
        ep_obs, ep_act = [], []
        terminated = truncated = False
        while not (terminated or truncated):
            action = np.clip(np.asarray(teacher(obs), dtype=np.float32).reshape(-1), -1.0, 1.0)
            ep_obs.append(np.asarray(obs, dtype=np.float32))
            ep_act.append(action)
            obs, _, terminated, truncated, info = env.step(action)
        success = bool(info.get("is_success", False))
        successes.append(success)
        if success or not only_successful:
            observations.extend(ep_obs)
            actions.extend(ep_act)
    obs_dim = env.observation_space.shape[0]
    act_dim = env.action_space.shape[0]
    return Demonstrations(np.asarray(observations, dtype=np.float32).reshape(-1, obs_dim),
                          np.asarray(actions, dtype=np.float32).reshape(-1, act_dim), successes)


class _PredictTeacher:
    """An SB3-style ``predict`` agent as a teacher callable."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.agent.predict(obs, deterministic=True)[0]

    def reset(self) -> None:
        if hasattr(self.agent, "reset"):
            self.agent.reset()


def mpc_teacher(env: gym.Env, **config: Any) -> Teacher:
    """The paper's planner (:class:`mpc_agent.MPCAgent` on ``env``, ``config`` overriding its settings)."""
    try:
        from mpc_agent import MPCAgent
    except ImportError as exc:
        raise ValueError(f"the MPC teacher needs the mpc_agent package: {exc}") from None
    return _PredictTeacher(MPCAgent(env, **config))


def pretrain(model: Any, demos: Demonstrations, vec_normalize: Any = None, epochs: int = 20, batch_size: int = 256,
             learning_rate: float = 1e-3, seed: int = 0) -> list[float]:
    """Behaviour-clone ``demos`` into ``model``'s policy; returns the mean loss of each epoch.

    :param model: an SB3 SAC, TD3, PPO or TQC model
    :param vec_normalize: the training env's :class:`~stable_baselines3.common.vec_env.VecNormalize`, if
        any: its observation statistics are first updated with the demonstrations (so the policy is
        cloned on inputs scaled as it will see them) when it is in training mode
    """
    import torch
    import torch.nn.functional as F

    if len(demos) == 0:
        raise ValueError("no demonstrations to clone (did the teacher load the boat in none of the episodes?)")
    if int(epochs) < 1 or int(batch_size) < 1:
        raise ValueError(f"epochs and batch_size must be >= 1, got {epochs!r} and {batch_size!r}")
    obs = demos.observations
    if vec_normalize is not None:
        if vec_normalize.training and vec_normalize.norm_obs:
            vec_normalize.obs_rms.update(obs)
        obs = vec_normalize.normalize_obs(obs)
    policy = model.policy
    device = policy.device
    obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device)
    act_t = torch.as_tensor(np.clip(demos.actions, -1.0, 1.0), dtype=torch.float32, device=device)
    # Every parameter on the path obs -> deterministic action gets a gradient; critics get none and stay.
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    generator = torch.Generator().manual_seed(int(seed))
    policy.set_training_mode(True)
    losses: list[float] = []
    n = obs_t.shape[0]
    for _ in range(int(epochs)):
        order = torch.randperm(n, generator=generator).to(device)
        total = 0.0
        for start in range(0, n, int(batch_size)):
            idx = order[start:start + int(batch_size)]
            pred = policy._predict(obs_t[idx], deterministic=True)
            loss = F.mse_loss(pred, act_t[idx])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * idx.shape[0]
        losses.append(total / n)
    policy.set_training_mode(False)
    if getattr(model, "actor_target", None) is not None:  # TD3: the target actor starts as the clone
        model.actor_target.load_state_dict(model.actor.state_dict())
    return losses
