"""Warm start by behaviour cloning: a teacher (the paper's planner) drives, the policy learns to imitate.

A teacher is any ``teacher(obs) -> action`` callable (normalised action in [-1, 1]); if it has a
``reset()`` method it is called at the start of every episode (the planner keeps per-episode state).
:func:`mpc_teacher` wraps :class:`mpc_agent.MPCAgent`. :func:`collect_demonstrations` runs it on the raw
10 Hz env (a planner re-solving every step is what it was built for); :func:`pretrain` regresses the
policy's deterministic action onto the teacher's (mean squared error) for any SB3 algorithm here, on
observations normalised as the training env will normalise them. :func:`dagger` then lets the clone
drive and the teacher label the states the clone visits (DAgger), so the clone learns to recover from its
own mistakes instead of only from the teacher's states, where small errors compound into misses.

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

__all__ = ["Teacher", "Demonstrations", "collect_demonstrations", "collect_parallel", "mpc_teacher", "pretrain",
           "dagger"]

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
                           only_successful: bool = False, options: dict[str, Any] | None = None,
                           driver: Teacher | None = None) -> Demonstrations:
    """Run ``n_episodes`` episodes (seeds ``seed, seed + 1, ...``) and keep the teacher's pairs.

    :param env: a single (not vectorised) ``TrailerLoading-v0``, without action repeat
    :param only_successful: keep only the episodes that loaded the boat (a failing teacher teaches failing)
    :param driver: who steers (default: the teacher). With a student here the teacher still labels every
        observation the student visits (DAgger's data): the teacher is asked at every step, so a planner
        keeps its per-episode state along the student's trajectory; ``successes`` are the driver's
    """
    if int(n_episodes) < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes!r}")
    reset = getattr(teacher, "reset", None)
    driver_reset = getattr(driver, "reset", None)
    observations: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    successes: list[bool] = []
    for episode in range(int(n_episodes)):
        obs, info = env.reset(seed=seed + episode, options=options)
        if callable(reset):
            reset()
        if callable(driver_reset):
            driver_reset()
        ep_obs, ep_act = [], []
        terminated = truncated = False
        while not (terminated or truncated):
            action = np.clip(np.asarray(teacher(obs), dtype=np.float32).reshape(-1), -1.0, 1.0)
            ep_obs.append(np.asarray(obs, dtype=np.float32))
            ep_act.append(action)
            if driver is not None:
                action = np.asarray(driver(obs), dtype=np.float32).reshape(-1)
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
             learning_rate: float = 1e-3, seed: int = 0, update_statistics: bool = True) -> list[float]:
    """Behaviour-clone ``demos`` into ``model``'s policy; returns the mean loss of each epoch.

    :param model: an SB3 SAC, TD3, PPO or TQC model
    :param vec_normalize: the training env's :class:`~stable_baselines3.common.vec_env.VecNormalize`, if
        any: its observation statistics are first updated with the demonstrations (so the policy is
        cloned on inputs scaled as it will see them) when it is in training mode and ``update_statistics``
    """
    import torch
    import torch.nn.functional as F

    if len(demos) == 0:
        raise ValueError("no demonstrations to clone (did the teacher load the boat in none of the episodes?)")
    if int(epochs) < 1 or int(batch_size) < 1:
        raise ValueError(f"epochs and batch_size must be >= 1, got {epochs!r} and {batch_size!r}")
    obs = demos.observations
    if vec_normalize is not None:
        if update_statistics and vec_normalize.training and vec_normalize.norm_obs:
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


def _collect_block(job: tuple[Any, ...]) -> Demonstrations:
    env_kwargs, teacher, n_episodes, seed, only_successful, options, driver = job
    from .config import make_single_env

    env = make_single_env(**env_kwargs)
    try:
        if isinstance(teacher, str):
            if teacher != "mpc":
                raise ValueError(f"unknown behaviour-cloning teacher {teacher!r}; choose 'mpc'")
            # Without the bail: it is a mode with hysteresis (reverse until the funnel margin recovers), so
            # its labels depend on history a memoryless clone cannot see; the planner loads as often without it.
            teacher = mpc_teacher(env, bail=False)
        return collect_demonstrations(env, teacher, n_episodes, seed, only_successful, options, driver)
    finally:
        env.close()


def collect_parallel(env_kwargs: dict[str, Any], teacher: str | Teacher, n_episodes: int, seed: int = 0,
                     workers: int = 1, only_successful: bool = False, options: dict[str, Any] | None = None,
                     driver: Teacher | None = None) -> Demonstrations:
    """:func:`collect_demonstrations` on ``gym.make("TrailerLoading-v0", **env_kwargs)``, over ``workers``
    processes (each its own env and teacher, a contiguous block of the seeds; pairs in seed order).

    The planner's ~8 ms per label makes collection the slow part of cloning; the result does not depend on
    ``workers``. ``teacher`` is ``"mpc"`` (a planner without its bail built in each process) or a callable; with
    ``workers > 1`` it and ``driver`` must pickle (they are copied into the workers).
    """
    if int(n_episodes) < 1 or int(workers) < 1:
        raise ValueError(f"need n_episodes >= 1 and workers >= 1, got {n_episodes!r} and {workers!r}")
    blocks = [b for b in np.array_split(np.arange(int(n_episodes)), min(int(workers), int(n_episodes))) if len(b)]
    jobs = [(dict(env_kwargs), teacher, len(b), int(seed) + int(b[0]), only_successful, options, driver)
            for b in blocks]
    if len(jobs) == 1:
        parts = [_collect_block(jobs[0])]
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        from .config import _default_start_method, warm_up

        method = _default_start_method()
        if method == "fork":  # forked workers inherit the compiled step kernel (see make_vec_env)
            warm_up(env_kwargs)
        with ProcessPoolExecutor(len(jobs), mp_context=mp.get_context(method)) as pool:
            parts = list(pool.map(_collect_block, jobs))
    obs_dim = parts[0].observations.shape[1]
    act_dim = parts[0].actions.shape[1]
    return Demonstrations(np.concatenate([p.observations for p in parts]).reshape(-1, obs_dim),
                          np.concatenate([p.actions for p in parts]).reshape(-1, act_dim),
                          [x for p in parts for x in p.successes])


def _policy_copy(policy: Any) -> Any:
    """A fresh SB3 policy with ``policy``'s weights (how ``BasePolicy.save``/``load`` rebuild one)."""
    copy = type(policy)(**policy._get_constructor_parameters())
    copy.load_state_dict(policy.state_dict())
    copy.set_training_mode(False)
    return copy


def dagger(model: Any, teacher: str | Teacher, env_kwargs: dict[str, Any], demos: Demonstrations, rounds: int,
           episodes: int, seed: int = 0, vec_normalize: Any = None, action_repeat: int = 1, workers: int = 1,
           **pretrain_kwargs: Any) -> tuple[Demonstrations, list[list[bool]], list[float]]:
    """DAgger (Ross, Gordon and Bagnell 2011, with the teacher steering only the first data): ``rounds``
    times, the current clone drives ``episodes`` episodes of ``gym.make("TrailerLoading-v0",
    **env_kwargs)`` (seeds from ``seed`` on, a new block per round), the teacher labels every observation
    it visits, the pairs join ``demos`` and ``model``'s policy is cloned again on all of them
    (:func:`pretrain`, continuing from its weights).

    :param model: an SB3 model already cloned on ``demos`` (:func:`pretrain`)
    :param teacher: ``"mpc"`` or a callable, as for :func:`collect_parallel`
    :param vec_normalize: the training env's VecNormalize (its statistics grow with the new observations)
    :param action_repeat: the clone holds each action this many control steps, as it will in training
    :param workers: processes for the episodes (:func:`collect_parallel`)
    :returns: all the pairs, each round's episode outcomes of the clone, the last cloning losses
    """
    from .agent import RLAgent

    if int(rounds) < 1 or int(episodes) < 1:
        raise ValueError(f"dagger needs rounds >= 1 and episodes >= 1, got {rounds!r} and {episodes!r}")
    outcomes: list[list[bool]] = []
    losses: list[float] = []
    for k in range(int(rounds)):
        # A copy of the policy alone drives (not the model, which holds the training env; not the policy
        # itself, whose last forward pass may hold tensors that need grad): it pickles into the workers.
        student = _PredictTeacher(RLAgent(_policy_copy(model.policy), vec_normalize, action_repeat))
        new = collect_parallel(env_kwargs, teacher, int(episodes), seed=int(seed) + k * int(episodes),
                               workers=workers, driver=student)
        outcomes.append(new.successes)
        if vec_normalize is not None and vec_normalize.training and vec_normalize.norm_obs:
            vec_normalize.obs_rms.update(new.observations)
        demos = Demonstrations(np.concatenate([demos.observations, new.observations]),
                               np.concatenate([demos.actions, new.actions]), demos.successes + new.successes)
        losses = pretrain(model, demos, vec_normalize, seed=int(seed) + k, update_statistics=False, **pretrain_kwargs)
    return demos, outcomes, losses
