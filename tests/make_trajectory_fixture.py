"""Record the reference trajectories of ``tests/test_trajectory_fixture.py``.

    python tests/make_trajectory_fixture.py [--out tests/data/trajectories.npz]

Written once with the code at commit acdf0fe (before issue 17's refactor of the simulator, the layouts
and the kernel cache) and kept: the test replays the same seeds and actions and asks for the same
numbers to the last bit, so a refactor that is meant to change nothing is checked against what the code
did before it. Regenerate it only for a change that is meant to change the trajectories, and say so in
the commit.

The rewards were recorded under 0.1.0's reward, which issue 24 kept as ``reward_weights="progress"``
(the default is now the shaped reward): the test compares them under that preset.

What is recorded, for seeds 0-4 of the ``paper`` scenario: a single ``TrailerLoading-v0`` and a 5-boat
vector env, each driven by :func:`pilot` (a proportional steer toward the docking point from the
observation), with every observation, reward, termination and numeric ``info`` entry: once from the
scenario's own starts (:data:`STEPS` steps), once from :data:`NEAR` starts 30 m behind the trailer
(:data:`NEAR_STEPS` steps: the camera, the loading zone, the guide-ons and the episode's end take part,
and the vector env autoresets); plus seed 0 with ``localization="raw"`` and ``"truth"``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

import atls_gym  # noqa: F401  (registers the env)

SEEDS = (0, 1, 2, 3, 4)
STEPS = 150
NEAR_STEPS = 250
NEAR = {"initial_pose": (-30.0, 0.6, 0.04), "initial_speed": 0.8}
FIXTURE = Path(__file__).parent / "data" / "trajectories.npz"
INFO_KEYS = ("status", "reward", "is_success", "true_state", "estimated_state", "longitudinal_error",
             "lateral_error", "heading_error", "distance", "wind", "wind_mean", "measured_wind", "anemometer",
             "rpm", "azimuth", "rpm_limit", "in_loading_zone", "guide_on_impact", "estimate_std",
             "bow_lateral_std")
"""The numeric ``info`` keys compared (``failure_reason`` is compared through ``status``)."""


def pilot(obs: np.ndarray, k: int) -> np.ndarray:
    """A deterministic action from the observation ``obs`` (13,) at step ``k``: ahead at 900 RPM (650 in the
    loading zone), steering the heading toward the docking point, with a slow weave so the actions vary."""
    x, y, c, s = (float(v) for v in obs[:4])
    bearing = math.atan2(-y, -x)
    error = math.atan2(math.sin(bearing - math.atan2(s, c)), math.cos(bearing - math.atan2(s, c)))
    steer = max(-1.0, min(1.0, -1.5 * error + 0.2 * math.sin(0.05 * k)))
    return np.array([0.45, steer], dtype=np.float32)


def single_run(seed: int, steps: int = STEPS, options: dict | None = None, **kwargs) -> dict[str, np.ndarray]:
    """One single-env run of ``steps`` steps from ``seed`` and ``options`` (after an episode's end, reset
    with seed + 100 and no options)."""
    env = gym.make("TrailerLoading-v0", **kwargs)
    obs, info = env.reset(seed=seed, options=options)
    rows: dict[str, list] = {"obs": [obs], "reward": [0.0], "terminated": [False],
                             **{key: [np.asarray(info[key], dtype=float)] for key in INFO_KEYS}}
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(pilot(obs, k))
        rows["obs"].append(obs)
        rows["reward"].append(reward)
        rows["terminated"].append(terminated)
        for key in INFO_KEYS:
            rows[key].append(np.asarray(info[key], dtype=float))
        if terminated or truncated:
            obs, info = env.reset(seed=seed + 100)
    env.close()
    return {key: np.array(value) for key, value in rows.items()}


def vector_run(seeds: tuple[int, ...] = SEEDS, steps: int = STEPS, options: dict | None = None,
               **kwargs) -> dict[str, np.ndarray]:
    """The vector env of ``len(seeds)`` boats reset with ``seeds`` and ``options``, ``steps`` steps (autoreset);
    ``kwargs`` go to the env."""
    env = gym.make_vec("TrailerLoading-v0", num_envs=len(seeds), vectorization_mode="vector_entry_point", **kwargs)
    obs, info = env.reset(seed=list(seeds), options=options)
    rows: dict[str, list] = {"obs": [obs], "reward": [np.zeros(len(seeds))],
                             "terminated": [np.zeros(len(seeds), bool)], "truncated": [np.zeros(len(seeds), bool)],
                             **{key: [np.asarray(info[key], dtype=float)] for key in INFO_KEYS}}
    for k in range(steps):
        actions = np.stack([pilot(o, k) for o in obs])
        obs, reward, terminated, truncated, info = env.step(actions)
        rows["obs"].append(obs)
        rows["reward"].append(reward)
        rows["terminated"].append(terminated)
        rows["truncated"].append(truncated)
        for key in INFO_KEYS:
            rows[key].append(np.asarray(info[key], dtype=float))
    env.close()
    return {key: np.array(value) for key, value in rows.items()}


def record() -> dict[str, np.ndarray]:
    """Every array of the fixture, keyed ``<run>/<field>``."""
    out: dict[str, np.ndarray] = {}
    runs = {f"single_seed{seed}": single_run(seed) for seed in SEEDS}
    runs.update({f"single_near_seed{seed}": single_run(seed, NEAR_STEPS, NEAR) for seed in SEEDS})
    runs["single_raw_seed0"] = single_run(0, NEAR_STEPS, NEAR, localization="raw")
    runs["single_truth_seed0"] = single_run(0, NEAR_STEPS, NEAR, localization="truth")
    runs["vector"] = vector_run()
    runs["vector_near"] = vector_run(steps=NEAR_STEPS, options=NEAR)
    for run, arrays in runs.items():
        for key, value in arrays.items():
            out[f"{run}/{key}"] = value
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=FIXTURE)
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **record())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
