"""Environment throughput, measured in one run so the ratios compare like with like.

    python benchmarks/env_speed.py [--seconds 3] [--repeats 3] [--render-frames 300]

Prints steps/s of ``TrailerLoading-v0`` through ``gym.make`` against ``Pendulum-v1`` (both with the
wrappers ``gym.make`` adds), and boat-steps/s of the native vector env at 1, 64 and 1024 boats. Each
figure is the best of ``--repeats`` timed windows (the machine is shared; the best window is the least
disturbed). Targets (issue 2): single env >= 2x Pendulum-v1; vector env at 1024 boats >= 100x the
single env.

The last line is a ceiling for any vector env with this model: the RK4 physics alone (the env's
compiled ``rk4_step``, its default 2 sub-steps per step, no actuators, wind gusts, trailer checks,
sensors, filter or reward) for 1024 boats spread over every core. A vector env cannot step boats faster
than it integrates them, so its ratio against the single env is bounded by this line's.

First (``--startup``, on by default) the time from a fresh ``python -c`` to the end of the first
``step``, for the single env and the vector env (64 boats), with the compiled-kernel cache cold (a new
empty ``$ATLS_GYM_CACHE``: the process compiles) and then warm (the same directory, a new process: it
loads the module compiled ahead of time, without numba; target issue 17: <= 1 s), and warm with numba's
cached kernels (``ATLS_GYM_KERNEL=jit``, what runs where the module cannot be built, and what every
process ran before). Each is one process; warm is the best of ``--repeats``.

Then the ``rgb_array`` render time per 640x480 frame (target issue 21: <= 10 ms) over an episode of
``--render-frames`` steps (a random agent on ``paper``, seed 0: the boat drifts, so the view changes as
its track grows), against the matplotlib figure the renderer reproduces (``MatplotlibRenderer``).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numba
import numpy as np

import atls_gym  # noqa: F401  (registers TrailerLoading-v0)
from atls_gym.backend import numba_version
from atls_gym.dynamics import rk4_step
from atls_gym.layout import REPORT
from atls_gym.params import PREMIER_INTRIGUE

_rk4 = numba_version(rk4_step)   # the kernel's integrator (atls_gym.kernel)
_R = REPORT.at

_FIRST_STEP = {
    "single": "import gymnasium as gym, numpy as np, atls_gym\n"
              "env = gym.make('TrailerLoading-v0'); env.reset(seed=0); env.step(np.zeros(2, np.float32))",
    "vector": "import gymnasium as gym, numpy as np, atls_gym\n"
              "env = gym.make_vec('TrailerLoading-v0', num_envs=64, vectorization_mode='vector_entry_point')\n"
              "env.reset(seed=0); env.step(np.zeros((64, 2)))",
}


def _rate(step, seconds: float, repeats: int, per_call: int = 1) -> float:
    best = 0.0
    for _ in range(repeats):
        n = 0
        start = time.perf_counter()
        deadline = start + seconds
        while True:
            for _ in range(100):
                step()
            n += 100
            now = time.perf_counter()
            if now >= deadline:
                break
        best = max(best, n * per_call / (now - start))
    return best


def single_env_rate(env_id: str, seconds: float, repeats: int) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(4096,) + env.action_space.shape).astype(np.float32)
    state = {"k": 0}

    def step() -> None:
        k = state["k"] = (state["k"] + 1) % len(actions)
        _, _, terminated, truncated, _ = env.step(actions[k])
        if terminated or truncated:
            env.reset()

    for _ in range(200):  # warm-up (and numba compilation, cached after the first run)
        step()
    rate = _rate(step, seconds, repeats)
    env.close()
    return rate


def vector_env_rate(num_envs: int, seconds: float, repeats: int) -> float:
    env = gym.make_vec("TrailerLoading-v0", num_envs=num_envs, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(64, num_envs, 2))
    state = {"k": 0}

    def step() -> None:
        k = state["k"] = (state["k"] + 1) % len(actions)
        env.step(actions[k])

    for _ in range(20):
        step()
    rate = _rate(step, seconds / 4 if num_envs > 64 else seconds, repeats, per_call=num_envs)
    env.close()
    return rate


@numba.njit
def _integrate_boat(i, states, params, h, substeps):  # pragma: no cover - compiled
    x, y, psi, u, v, r = states[i]
    for _ in range(substeps):   # 900 RPM, 0.1 rad azimuth, a 6 m/s wind from 1 rad, no current
        x, y, psi, u, v, r = _rk4(x, y, psi, u, v, r, 900.0, 0.1, 6.0, 1.0, 0.0, 0.0, h, params[0], 0.0)
    states[i] = x, y, psi, u, v, r


@numba.njit(parallel=True)
def _integrate(states, params, h, substeps):  # pragma: no cover - compiled
    for i in numba.prange(states.shape[0]):
        _integrate_boat(i, states, params, h, substeps)


def physics_ceiling_rate(num_boats: int, seconds: float, repeats: int, substeps: int = 2) -> float:
    """Boat-steps/s of the RK4 physics alone (``substeps`` steps of 0.1 s / substeps) on all cores."""
    params = PREMIER_INTRIGUE.as_record()
    states = np.zeros((num_boats, 6))
    states[:, 3] = 1.0
    h = 0.1 / substeps
    _integrate(states, params, h, substeps)   # compile
    return _rate(lambda: _integrate(states, params, h, substeps), seconds / 4, repeats, per_call=num_boats)


def first_step_seconds(kind: str, cache: str, mode: str = "auto") -> tuple[float, float]:
    """Wall and CPU time [s] of a fresh ``python -c`` that makes the env ``kind`` (single or vector), resets
    it and steps it once, with ``$ATLS_GYM_CACHE`` at ``cache`` and ``$ATLS_GYM_KERNEL`` at ``mode``
    (interpreter start-up included). On a shared machine the CPU time is what an idle core would take."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", _FIRST_STEP[kind]], check=True,
                   env={**os.environ, "ATLS_GYM_CACHE": cache, "ATLS_GYM_KERNEL": mode},
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def render_times(frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame wall and CPU times [s] of ``env.render()`` over an episode, and the matplotlib reference's
    wall times on a sample of the same frames."""
    from atls_gym.render import MatplotlibRenderer

    env = gym.make("TrailerLoading-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.action_space.seed(0)
    env.render()   # fonts and the first view
    fast, cpu, ref = [], [], []
    reference = MatplotlibRenderer(env.unwrapped.params, env.unwrapped.trailer)
    u = env.unwrapped
    for k in range(frames):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        start, start_cpu = time.perf_counter(), time.process_time()
        env.render()
        fast.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
        if k % 30 == 0:   # the reference is ~40x slower: a sample of the same frames
            rep = u._sim.report[0]
            start = time.perf_counter()
            t = _R.true_state
            reference.frame([(rep[t], rep[t + 1], rep[t + 2])], [np.array(u._track)],
                            (rep[_R.wind_speed], rep[_R.wind_from]), title="t")
            ref.append(time.perf_counter() - start)
        if terminated or truncated:
            env.reset()
    env.close()
    return np.array(fast), np.array(cpu), np.array(ref)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="length of one timed window")
    parser.add_argument("--repeats", type=int, default=3, help="timed windows per figure (best kept)")
    parser.add_argument("--render-frames", type=int, default=300, help="frames rendered for the render time")
    parser.add_argument("--no-startup", dest="startup", action="store_false",
                        help="skip the time to the first step (cold and warm kernel cache)")
    args = parser.parse_args()
    if args.startup:
        for kind in ("single", "vector"):
            with tempfile.TemporaryDirectory(prefix="atls_cache_") as cache:
                cold = first_step_seconds(kind, cache)
                warm = min(first_step_seconds(kind, cache) for _ in range(max(1, args.repeats)))
                first_step_seconds(kind, cache, "jit")   # (numba's kernels compiled into the same cache)
                jit = min(first_step_seconds(kind, cache, "jit") for _ in range(max(1, args.repeats)))
            print(f"fresh python -c to the first step, {kind} env: cold cache {cold[0]:.1f} s (compiles; CPU "
                  f"{cold[1]:.1f} s), warm {warm[0]:.2f} s (CPU {warm[1]:.2f} s; target <= 1 s); numba's cached "
                  f"kernels (ATLS_GYM_KERNEL=jit) warm {jit[0]:.2f} s (CPU {jit[1]:.2f} s), {jit[0] / warm[0]:.1f}x")
    if args.render_frames > 0:   # first: the vector env's threads would share the cores with it afterwards
        wall, cpu, ref = (1e3 * a for a in render_times(args.render_frames))
        print(f"render rgb_array 640x480, per frame: {np.mean(wall):.2f} ms mean, median {np.median(wall):.2f}, "
              f"p99 {np.percentile(wall, 99):.2f}, max {wall.max():.2f} (target <= 10 ms; {len(wall)} frames); "
              f"CPU {np.mean(cpu):.2f} ms mean")
        print(f"  the matplotlib figure of the same frames: {np.mean(ref):.1f} ms mean "
              f"({np.mean(ref) / np.mean(wall):.0f}x; {len(ref)} frames)")
    pendulum = single_env_rate("Pendulum-v1", args.seconds, args.repeats)
    single = single_env_rate("TrailerLoading-v0", args.seconds, args.repeats)
    print(f"{'env':<42} {'steps/s':>12} {'ratio':>10}")
    print(f"{'Pendulum-v1 (gym.make)':<42} {pendulum:>12,.0f} {'1.00x':>10}")
    print(f"{'TrailerLoading-v0 (gym.make)':<42} {single:>12,.0f} {single / pendulum:>9.2f}x  vs Pendulum-v1 "
          f"(target >= 2x)")
    for n in (1, 64, 1024):
        rate = vector_env_rate(n, args.seconds, args.repeats)
        note = " (target >= 100x)" if n == 1024 else ""
        print(f"{f'TrailerLoading-v0 vector, {n} boats':<42} {rate:>12,.0f} {rate / single:>9.2f}x  vs single env"
              f"{note}  [boat-steps/s]")
    ceiling = physics_ceiling_rate(1024, args.seconds, args.repeats)
    print(f"{'RK4 physics alone, 1024 boats':<42} {ceiling:>12,.0f} {ceiling / single:>9.2f}x  vs single env"
          f"  [boat-steps/s on {numba.get_num_threads()} threads: the vector env's ceiling]")


if __name__ == "__main__":
    main()
