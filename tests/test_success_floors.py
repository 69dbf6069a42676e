"""Success floors: short seeded campaigns of the planner and of every committed model load at least as many
episodes as their documented 200-episode figures allow.

Each figure is the README's (and the command that measured it is beside it there). Its floor is
:func:`~atls_gym.evaluation.stats.success_floor`: the binomial 1 % quantile of the short campaign at the
lower end of the figure's Wilson 95 % interval, so an agent as good as documented falls below it less than
once in a hundred seeds, and a planner or a model that broke (a wrong sign, a lost file, an untrained
network) falls below it. The seeds are fixed, so a run is repeatable; the floor is what allows for the
platform's floating point changing an episode or two.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from atls_gym.evaluation.campaign import CampaignSpec, run_campaign
from atls_gym.evaluation.stats import success_floor

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PLANNER = {"preset": "paper", "bail": False, "step_budget": None}   # the paper's planner, load-independent


@dataclass(frozen=True)
class Figure:
    """A documented success figure: ``successes``/``trials`` of ``agent`` (``mpc`` or ``ALGO:PATH`` of a
    committed model, the path from the repository's root) on seeds 0.. of ``scenario``, and the size of the
    seeded campaign that checks it."""

    label: str
    agent: str
    scenario: str
    successes: int
    trials: int
    episodes: int
    localization: str = "kf"
    agent_options: dict[str, Any] = field(default_factory=dict)

    @property
    def floor(self) -> int:
        return success_floor(self.successes, self.trials, self.episodes)


FIGURES = [
    # atls reproduce --episodes 200 (docs/reproduce/paper40): first attempt, bail off
    Figure("planner, paper", "mpc", "paper", 108, 200, 10, agent_options=PLANNER),
    # atls evaluate --agent mpc --scenario calm --episodes 200 (README, "The planner, measured")
    Figure("planner, calm", "mpc", "calm", 104, 200, 10, agent_options=PLANNER),
    # python benchmarks/rl_vs_mpc.py --agent sac:rl_agents/models/sac_clone_paper --episodes 200 (40 episodes
    # here: at 23 % a 10-episode floor would be 0, which checks nothing)
    Figure("sac_clone_paper", "sac:rl_agents/models/sac_clone_paper", "paper", 46, 200, 40),
    # python benchmarks/rl_vs_mpc.py --agent ppo:rl_agents/models/ppo_scratch_paper --episodes 200
    Figure("ppo_scratch_paper", "ppo:rl_agents/models/ppo_scratch_paper", "paper", 56, 200, 40),
    # atls evaluate --agent ppo:rl_agents/models/ppo_calm_truth --scenario calm --localization truth --episodes 200
    Figure("ppo_calm_truth", "ppo:rl_agents/models/ppo_calm_truth", "calm", 198, 200, 10, localization="truth"),
]


def test_every_committed_model_has_a_figure() -> None:
    models = {p.name for p in (ROOT / "rl_agents" / "models").iterdir() if (p / "model.zip").is_file()}
    assert models == {f.agent.rpartition("/")[2] for f in FIGURES if f.agent != "mpc"}


@pytest.mark.slow
@pytest.mark.parametrize("figure", FIGURES, ids=lambda f: f.label)
def test_seeded_campaign_loads_at_least_the_floor(figure: Figure, tmp_path, request) -> None:
    if figure.agent == "mpc":
        request.getfixturevalue("compiled_planner")   # the session's one compile, which the workers load
    algo, _, path = figure.agent.partition(":")
    agent = f"{algo}:{ROOT / path}" if path else algo     # a committed model, wherever pytest runs from
    spec = CampaignSpec(agent=agent, scenario=figure.scenario, episodes=figure.episodes, seed=0,
                        localization=figure.localization, agent_options=figure.agent_options)
    summary = run_campaign(spec, str(tmp_path), workers=2 if figure.agent == "mpc" else 1, plots=False).summary
    assert summary["successes"] >= figure.floor > 0, (
        f"{figure.label}: {summary['successes']}/{figure.episodes} loaded, below the floor {figure.floor} of "
        f"{figure.successes}/{figure.trials}; failures {summary['failure_reasons']}")


@pytest.mark.parametrize("figure", FIGURES, ids=lambda f: f.label)
def test_the_readme_states_each_figure_with_its_floor(figure: Figure) -> None:
    lines = [line for line in README.read_text(encoding="utf-8").splitlines()
             if f"{figure.successes}/{figure.trials}" in line and f"floor {figure.floor}/{figure.episodes}" in line]
    assert lines, f"README: no line gives {figure.label}'s {figure.successes}/{figure.trials} with its floor " \
                  f"{figure.floor}/{figure.episodes}"
