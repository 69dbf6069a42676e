"""The same seeds give the same trajectories as before issue 17's refactor, to the last bit.

``tests/data/trajectories.npz`` was recorded by ``tests/make_trajectory_fixture.py`` with the code of
commit acdf0fe (the layouts by position, the simulator in one module, no kernel cache). Every run is
replayed here with the same seeds, options and actions, on the kernel compiled ahead of time and on numba's
JIT; observations, rewards, terminations and every numeric ``info`` entry must be equal, not close.

The fixture's rewards are 0.1.0's (issue 24 made the shaped reward the default and kept 0.1.0's as the
``"progress"`` preset): each run is replayed under the default reward, where everything but the rewards
must be equal (the reward acts on nothing else), and under ``reward_weights="progress"``, where the
rewards must be equal too.
"""

from __future__ import annotations

import numpy as np
import pytest

from make_trajectory_fixture import FIXTURE, NEAR, NEAR_STEPS, SEEDS, single_run, vector_run

pytestmark = pytest.mark.skipif(not FIXTURE.exists(), reason="fixture not recorded")


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(params=["auto", "jit"], autouse=True)
def kernel(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Every run on both kernels: the one compiled ahead of time (the default) and numba's JIT
    (``ATLS_GYM_KERNEL=jit``, also what runs where the first cannot be built)."""
    monkeypatch.setenv("ATLS_GYM_KERNEL", request.param)
    return request.param


REWARDS = [None, "progress"]
"""The default reward (the fixture's rewards differ: not compared) and 0.1.0's, the fixture's."""


def _assert_same(run: str, arrays: dict[str, np.ndarray], reference: dict[str, np.ndarray],
                 reward: str | None) -> None:
    keys = sorted(k.split("/", 1)[1] for k in reference if k.startswith(run + "/"))
    assert sorted(arrays) == keys, run
    for key in keys:
        if key == "reward" and reward != "progress":
            assert not np.array_equal(arrays[key], reference[f"{run}/{key}"]), f"{run}: the default reward is 0.1.0's"
            continue
        np.testing.assert_array_equal(arrays[key], reference[f"{run}/{key}"], err_msg=f"{run}: {key}")


@pytest.mark.parametrize("reward", REWARDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_single_env_trajectory_unchanged(seed: int, reward: str | None, reference: dict[str, np.ndarray]) -> None:
    _assert_same(f"single_seed{seed}", single_run(seed, reward_weights=reward), reference, reward)
    _assert_same(f"single_near_seed{seed}", single_run(seed, NEAR_STEPS, NEAR, reward_weights=reward), reference,
                 reward)


@pytest.mark.parametrize("reward", REWARDS)
@pytest.mark.parametrize("localization", ["raw", "truth"])
def test_single_env_other_observation_sources_unchanged(localization: str, reward: str | None,
                                                        reference: dict[str, np.ndarray]) -> None:
    _assert_same(f"single_{localization}_seed0",
                 single_run(0, NEAR_STEPS, NEAR, localization=localization, reward_weights=reward), reference, reward)


@pytest.mark.parametrize("reward", REWARDS)
def test_vector_env_trajectories_unchanged(reward: str | None, reference: dict[str, np.ndarray]) -> None:
    _assert_same("vector", vector_run(reward_weights=reward), reference, reward)
    _assert_same("vector_near", vector_run(steps=NEAR_STEPS, options=NEAR, reward_weights=reward), reference, reward)
