"""What each reward preset tells an agent before it has ever loaded: the returns of scripted failing policies.

    python benchmarks/reward_landscape.py [--episodes 6] [--gamma 0.995] [--scenario paper]

Four scripted policies that never load (rush at the docking point at full ahead, loiter in neutral, circle
at half ahead and full lock, run full astern) play the same seeded episodes (true state) under each
reward preset of :data:`atls_gym.reward.REWARD_PRESETS`. For each the table gives the mean undiscounted
return (SB3's ``ep_rew_mean``) and the mean discounted return from the start at ``--gamma`` (the
training's; 0.995 is the shaping's), which is what PPO and SAC maximise, over the episodes that did not
load (a rusher loads now and then by chance). How far apart those lie is the gradient a policy-gradient
method can climb before its first success: a preset whose failing policies all return the same gives it
none, and learning must wait for a success by chance.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import atls_gym  # noqa: F401  (registers TrailerLoading-v0)
from atls_gym import ENV_ID
from atls_gym.reward import REWARD_PRESETS


def rush(obs: np.ndarray) -> np.ndarray:
    """Full ahead, steered at the docking point (ends at the trailer: grounded or a collision)."""
    psi = math.atan2(obs[3], obs[2])
    bearing = math.atan2(-obs[1], -obs[0])
    error = math.atan2(math.sin(bearing - psi), math.cos(bearing - psi))
    return np.array([1.0, float(np.clip(-2.0 * error, -1.0, 1.0))], np.float32)


POLICIES = {"rush in": rush,
            "loiter": lambda obs: np.zeros(2, np.float32),
            "circle": lambda obs: np.array([0.5, 1.0], np.float32),
            "full astern": lambda obs: np.array([-1.0, 0.0], np.float32)}


def returns(policy, reward: str, episodes: int, gamma: float, scenario: str) -> tuple[np.ndarray, np.ndarray, list]:
    """(undiscounted returns, discounted returns, ends) of ``episodes`` seeded episodes (seeds 0..)."""
    env = gym.make(ENV_ID, scenario=scenario, localization="truth", reward_weights=reward)
    total, discounted, ends = [], [], []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        g = d = 0.0
        k, done = 0, False
        while not done:
            obs, r, term, trunc, info = env.step(policy(obs))
            g, d, k, done = g + r, d + gamma ** k * r, k + 1, term or trunc
        total.append(g)
        discounted.append(d)
        ends.append(info.get("failure_reason") or ("time-out" if trunc else "loaded"))
    env.close()
    return np.array(total), np.array(discounted), ends


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6, help="seeded episodes per policy (seeds 0..N-1)")
    parser.add_argument("--gamma", type=float, default=0.995, help="the training's discount")
    parser.add_argument("--scenario", default="paper", help="scenario of the episodes")
    args = parser.parse_args()
    print(f"| reward preset | policy | loaded | return | discounted return (gamma {args.gamma:g}) of the failed "
          f"episodes, mean ± std | ends |")
    print("|---|---|---|---|---|---|")
    for reward in REWARD_PRESETS:
        means = []
        for name, policy in POLICIES.items():
            g, d, ends = returns(policy, reward, args.episodes, args.gamma, args.scenario)
            failed = np.array([end != "loaded" for end in ends])
            means.append(d[failed].mean())
            print(f"| {reward} | {name} | {int((~failed).sum())}/{len(ends)} | {g.mean():.1f} | "
                  f"{d[failed].mean():.2f} ± {d[failed].std():.2f} | {', '.join(sorted(set(ends)))} |")
        print(f"| {reward} | spread of the failed episodes' means | | | {max(means) - min(means):.2f} | |")


if __name__ == "__main__":
    main()
