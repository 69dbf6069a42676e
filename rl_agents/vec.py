"""An SB3 ``VecEnv`` over the native batched ``TrailerLoading-v0``: N boats, one compiled kernel call a step.

:class:`BatchedVecEnv` wraps ``gym.make_vec("TrailerLoading-v0", num_envs=N,
vectorization_mode="vector_entry_point")`` (:class:`~atls_gym.envs.TrailerLoadingVectorEnv`) in SB3's
semantics, so that SB3's algorithms, ``VecNormalize``, ``VecMonitor`` and ``EvalCallback`` use it as they use
a ``DummyVecEnv`` of single envs, and get the same transitions for the same seeds:

* ``step`` resets a boat whose episode ended in the same call (SB3's auto-reset, where Gymnasium's vector
  env resets on the next step): the returned observation is the new episode's first,
  ``infos[i]["terminal_observation"]`` the last one of the ended episode, and
  ``infos[i]["TimeLimit.truncated"]`` is true for a time-out that did not also terminate;
* ``seed(s)`` seeds boat ``i`` with ``s + i`` at the next ``reset()`` (as ``DummyVecEnv`` seeds env ``i``),
  ``set_options`` passes reset options;
* ``get_attr``/``set_attr``/``env_method`` reach the curriculum (:class:`~rl_agents.curriculum.StartCurriculum`:
  ``set_difficulty``, ``difficulty``) or else the native env (``scenario``, ``reward_weights``,
  ``render_mode``, ...). The boats share one env object, so ``set_attr`` and ``env_method`` act on all of
  them or refuse a subset of indices.

Infos: by default only a boat whose episode ended gets its info dict (the single env's keys plus the two
above and ``curriculum_difficulty`` with a curriculum); the others get ``{}``: building 20 keys for every boat
every step would cost more than the physics. ``full_infos=True`` gives every boat the single env's info at
every step, as ``DummyVecEnv`` does.

The kernel's numba threads: from 256 boats on the native env spreads the boats over numba threads
(:data:`atls_gym.simulator.PARALLEL_MIN_BOATS`). Beside a learner on the same cores those threads compete
with torch's: PPO on 256 boats trained at 1.7k steps/s with them, 10k steps/s without
(``benchmarks/rl_throughput.py``, 2 shared cores). Even on one thread, that kernel starts numba's OpenMP
pool, whose libgomp torch's MKL shares, and its spin-waiting under torch's ``tanh`` slowed two PPO
trainings on the two cores 4-10x each (on 256 boats, ~5k steps/s each against ~19k on 128). So
``threads=1`` (the default) steps the boats in the serial kernel whatever their number, which never calls
numba's thread functions; ``threads=k`` > 1 steps the parallel kernel on k threads from 256 boats;
``None`` leaves numba's setting.

There are no Gymnasium wrappers on the boats: episode statistics come from SB3's ``VecMonitor`` around
this env, and action repeat is not available here (train at the env's 10 Hz).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numba
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from atls_gym import ENV_ID

__all__ = ["BatchedVecEnv", "make_batched_env"]


class BatchedVecEnv(VecEnv):
    """``num_envs`` boats of ``TrailerLoading-v0`` stepped together, behind SB3's ``VecEnv`` interface.

    :param num_envs: boats N
    :param env_kwargs: the env's arguments, as for ``gym.make("TrailerLoading-v0", ...)``
        (``max_episode_steps`` among them: the time limit, default 2000 steps = 200 s)
    :param curriculum: a :class:`~rl_agents.curriculum.StartCurriculum` that picks each new episode's
        scenario, or ``None`` (the env's own scenario)
    :param curriculum_seed: seed of the curriculum's own draws (which never touch the boats' generators)
    :param full_infos: every boat's info at every step (default: only boats whose episode ended)
    :param threads: numba threads of the kernel during a step (module docstring; ``None``: numba's own)
    """

    def __init__(self, num_envs: int, env_kwargs: dict[str, Any] | None = None, *, curriculum: Any = None,
                 curriculum_seed: int | None = None, full_infos: bool = False, threads: int | None = 1) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer))
                                    or not 1 <= threads <= numba.config.NUMBA_NUM_THREADS):
            raise ValueError(f"threads must be None or an integer in [1, {numba.config.NUMBA_NUM_THREADS}], "
                             f"got {threads!r}")
        self.threads = None if threads is None else int(threads)
        kwargs = dict(env_kwargs or {})
        self.venv = gym.make_vec(ENV_ID, num_envs=int(num_envs), vectorization_mode="vector_entry_point", **kwargs)
        if self.threads == 1:
            self.venv.unwrapped.parallel_kernel = False
        self.env_kwargs = kwargs
        self.curriculum = curriculum
        if curriculum is not None:
            curriculum.bind(self.venv.unwrapped.scenario)
        self._curriculum_rng = np.random.default_rng(curriculum_seed)
        self.full_infos = bool(full_infos)
        self._actions: np.ndarray | None = None
        self._started = False
        self._difficulty = np.ones(int(num_envs))  # of each boat's current episode
        super().__init__(int(num_envs), self.venv.single_observation_space, self.venv.single_action_space)

    # -- stepping -------------------------------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        seeds = list(self._seeds)
        same_options = all(o == self._options[0] for o in self._options)
        if not self._started or (self.curriculum is None and same_options):
            obs, infos = self.venv.reset(seed=seeds, options=dict(self._options[0]) if same_options else None)
            self.reset_infos = self._boat_infos(infos, range(self.num_envs))
            self._started = True
        if self.curriculum is not None or not same_options:
            # Boat by boat, each with its own options or the curriculum's scenario; a seed given is used
            # again, so a boat starts as a single env reset with that seed would.
            for i in range(self.num_envs):
                obs, infos = self._reset_boats(np.arange(self.num_envs) == i, seeds[i], self._options[i])
                self.reset_infos[i] = self._boat_infos(infos, [i])[0]
        self._reset_seeds()
        self._reset_options()
        return np.array(obs, dtype=np.float32)

    def _reset_boats(self, mask: np.ndarray, seed: int | None = None,
                     options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the boats of ``mask`` (one boat when the curriculum draws its scenario)."""
        seeds: list[int | None] = [None] * self.num_envs
        if seed is not None:
            seeds[int(np.flatnonzero(mask)[0])] = seed
        if self.curriculum is not None:
            scenario, difficulty = self.curriculum.draw(self._curriculum_rng)
            self.venv.unwrapped.scenario = scenario   # the native env draws its starts from .scenario
            self._difficulty[mask] = difficulty
        return self.venv.reset(seed=seeds, options={**(options or {}), "reset_mask": mask})

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        if self.threads is None or not self.venv.unwrapped.parallel_kernel:
            obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        else:
            before = numba.get_num_threads()
            numba.set_num_threads(self.threads)
            try:
                obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
            finally:
                numba.set_num_threads(before)
        self._actions = None
        obs = np.array(obs, dtype=np.float32)
        dones = terminated | truncated
        ended = np.flatnonzero(dones)
        if self.full_infos:
            out = self._boat_infos(infos, range(self.num_envs))
            for i, info in enumerate(out):
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        else:
            out = [{} for _ in range(self.num_envs)]
            for i, info in zip(ended, self._boat_infos(infos, ended)):
                out[i] = info
        for i in ended:
            info = out[i]
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            info["terminal_observation"] = obs[i].copy()
            if self.curriculum is not None:
                info["curriculum_difficulty"] = float(self._difficulty[i])
        if ended.size:
            # SB3's auto-reset, now (the native env would reset these boats on the next step).
            masks = [dones] if self.curriculum is None else [np.arange(self.num_envs) == i for i in ended]
            for mask in masks:
                new_obs, new_infos = self._reset_boats(mask)
                obs[mask] = new_obs[mask]
                for i, info in zip(np.flatnonzero(mask), self._boat_infos(new_infos, np.flatnonzero(mask))):
                    self.reset_infos[i] = info
        return obs, np.asarray(rewards, dtype=np.float32), dones, out

    def _boat_infos(self, infos: dict[str, Any], boats: Sequence[int] | np.ndarray) -> list[dict[str, Any]]:
        """The single env's info dicts of ``boats`` from the vector env's info arrays."""
        keys = [k for k in infos if not k.startswith("_")]
        out = []
        for i in boats:
            info = {k: infos[k][i] for k in keys}
            if info.get("failure_reason") is None:   # the single env has no key without a failure
                info.pop("failure_reason", None)
            out.append(info)
        return out

    # -- the envs' attributes ---------------------------------------------------------------------------------

    def _owner(self, name: str) -> Any:
        if self.curriculum is not None and hasattr(self.curriculum, name):
            return self.curriculum
        return self.venv.unwrapped

    def _indices(self, indices: VecEnvIndices, what: str) -> list[int]:
        idx = list(self._get_indices(indices))
        for i in idx:
            if not 0 <= int(i) < self.num_envs:
                raise IndexError(f"{what}: env index {i} out of range for {self.num_envs} boats")
        return idx

    def _all(self, indices: VecEnvIndices, what: str) -> list[int]:
        idx = self._indices(indices, what)
        if sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(f"{what}: the {self.num_envs} boats of a BatchedVecEnv share one env, so it applies to "
                             f"all of them or none (got indices {idx})")
        return idx

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of the curriculum (if it has it) or of the native env, once per index."""
        idx = self._indices(indices, "get_attr")
        value = getattr(self._owner(attr_name), attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute on the curriculum (if it has it) or on the native env, for all boats."""
        self._all(indices, "set_attr")
        setattr(self._owner(attr_name), attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call the method of the curriculum (if it has it) or of the native env once, for all boats."""
        idx = self._all(indices, "env_method")
        result = getattr(self._owner(method_name), method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """No boat is wrapped (episode statistics come from ``VecMonitor``)."""
        return [False for _ in self._indices(indices, "env_is_wrapped")]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame of all the boats (``render_mode="rgb_array"``)."""
        return [self.venv.render()]

    def close(self) -> None:
        self.venv.close()


def make_batched_env(num_envs: int, seed: int | None, env_kwargs: dict[str, Any] | None = None, *,
                     curriculum: Any = None, monitor_file: str | None = None) -> Any:
    """A :class:`BatchedVecEnv` seeded ``seed`` (boat i: ``seed + i``) inside SB3's ``VecMonitor`` (episode
    returns, lengths and ``is_success`` to ``monitor_file``, a CSV, if given)."""
    from stable_baselines3.common.vec_env import VecMonitor

    env = BatchedVecEnv(num_envs, env_kwargs, curriculum=curriculum,
                        curriculum_seed=None if seed is None else int(seed) + 1_000_003)
    env.seed(seed)
    info_keywords: tuple[str, ...] = ("is_success",) + (("curriculum_difficulty",) if curriculum is not None else ())
    return VecMonitor(env, filename=monitor_file, info_keywords=info_keywords)
