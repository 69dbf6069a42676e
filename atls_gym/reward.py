"""The reward of ``TrailerLoading-v0``: potential-based shaping toward a loaded boat, and terminal rewards.

Per 0.1 s control step, from the true state before (s) and after (s') the step, with a the normalised
action::

    r = gamma * Phi(s') - Phi(s)          shaping; Phi(s') = 0 when s' ends the episode (loaded or failed)
        - time - effort * |a|^2
        + success  [s' loaded]   - failure  [s' failed]
        + progress * (d - d') - alignment * exp(-d'/20 m) (|lat'| + 5 |head'|)    (the "progress" preset only)

**The potential** (:func:`potential`) rises from 0 far out to ``potential`` (the scale W) at the docking
point, lined up::

    Phi = W * [ (1 - k) * (1 - min(d, D) / D)                       progress along the approach
                + k * exp(-d / L) * exp(-|lat| / Y - |head| / H) ]   lined up near the mouth

with d the bow's distance to the docking point, lat the bow's lateral offset and head the heading error
(:func:`~atls_gym.trailer.docking_errors`), k = ``alignment_share``, D = ``approach_range``, L =
``near_range``, Y = ``lateral_scale``, H = ``heading_scale``.

**Why shaping cannot change the best policy** (Ng, Harada & Russell 1999, "Policy invariance under reward
transformations"): with F = gamma Phi(s') - Phi(s) and Phi = 0 on ending states, every policy's
discounted value changes by the same -Phi(s_0), so the ordering of all policies, and the best one, are
those of the unshaped reward (time, effort, the terminal rewards). This needs the algorithm's discount
to be ``gamma``; a time-out is a truncation, bootstrapped by the algorithm, so Phi there is not zeroed.

**Why only loading pays** (the undiscounted episode return G, what SB3 logs as ``ep_rew_mean``; 0 <= Phi
<= W). The shaping terms of an episode of T steps sum to -Phi(s_0) - (1 - gamma) sum_{0<t<T} Phi(s_t) <= 0
when it terminates, and to at most gamma W more when it is truncated. So, with the defaults:

* a failure returns G <= -failure < 0;
* a time-out after T steps returns G <= gamma W - time T < 0 for T > gamma W / time (1592 steps; the
  registered limit is 2000);
* loading within T steps returns G >= success - W (1 + (1 - gamma) T) - (time + 2 effort) T > 0 for T <=
  2000 (600 - 440 - 70).

And in discounted terms, for an agent that never loads, failing costs no more than waiting forever
(``failure <= time / (1 - gamma)``), so trying is never the worse choice before the first success, but
for the effort it costs. The other side of that coin: every failing policy then has about the same
discounted value, -Phi(s_0) - 5, so shaping gives an agent no gradient toward the trailer before it has
loaded (``benchmarks/reward_landscape.py``: four scripted failing policies within 1.25 of one another).

``tests/test_rl_reward.py`` checks the ordering with scripted policies (loiter, rush in, the planner).

The functions here are model functions (:mod:`atls_gym.backend`); the simulator's kernel compiles them.
They read the weights from the ``w_``-prefixed record of :meth:`RewardWeights.as_record` (numba), or
from :meth:`RewardWeights.record` (numpy, any batch shape).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .backend import exp, fabs, fmin, model_function, select
from .params import resolve_preset
from .trailer import LOADED, RUNNING

__all__ = ["RewardWeights", "REWARD_PRESETS", "resolve_reward", "potential", "step_reward"]


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms per 0.1 s step and the shape of the potential (module docstring).

    The defaults are the ``"shaped"`` preset; ``REWARD_PRESETS["progress"]`` holds the weights of
    version 0.1.0 (no shaping, a per-metre progress term).
    """

    progress: float = 0.0
    """Per metre the bow gets closer to the docking point (not potential-based: the "progress" preset)."""
    alignment: float = 0.0
    """Times exp(-d / 20 m) (|lateral error| m + 5 |heading error| rad) of the bow, per step (the "progress"
    preset)."""
    effort: float = 0.005
    """Times the squared norm of the normalised action."""
    success: float = 600.0
    """Bonus when the boat loads."""
    failure: float = 5.0
    """Penalty when the episode ends in a collision, misaligned or too fast arrival, grounding or out of bounds.

    No more than waiting forever costs (``time / (1 - gamma)``, 5 with the defaults): to an agent that has
    not loaded yet, trying must never look worse than keeping away. With a larger penalty that agent learns
    to loiter until the time-out (SAC did, with 100; ``benchmarks/rl_vs_mpc.md``), and so did PPO with 50
    here before any success."""
    time: float = 0.025
    """Cost per step: a time-out must cost more than the potential can give back (time x 2000 > gamma x
    potential)."""
    potential: float = 40.0
    """W, the potential at the docking point, lined up (0: no shaping)."""
    gamma: float = 0.995
    """Discount of the shaping: use the same in the algorithm (then shaping keeps its best policy)."""
    approach_range: float = 250.0
    """D [m]: the progress part of the potential falls linearly to 0 at this bow distance (the arena's radius)."""
    alignment_share: float = 0.5
    """k: the share of W that is earned by lining up near the mouth."""
    near_range: float = 20.0
    """L [m]: the alignment part fades as exp(-d / L) with the bow's distance."""
    lateral_scale: float = 1.0
    """Y [m]: the alignment part falls by 1/e per this much lateral offset of the bow."""
    heading_scale: float = 0.2
    """H [rad]: ... and per this much heading error."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"RewardWeights.{f.name} must be a finite number, got {value!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"RewardWeights.gamma must be in (0, 1], got {self.gamma!r}")
        if not 0.0 <= self.alignment_share <= 1.0:
            raise ValueError(f"RewardWeights.alignment_share must be in [0, 1], got {self.alignment_share!r}")
        for name in ("approach_range", "near_range", "lateral_scale", "heading_scale"):
            if getattr(self, name) <= 0:
                raise ValueError(f"RewardWeights.{name} must be positive, got {getattr(self, name)!r}")

    def flat_items(self) -> list[tuple[str, float]]:
        """``("w_" + field, value)`` pairs: the names the model functions read."""
        return [(f"w_{f.name}", float(getattr(self, f.name))) for f in fields(self)]

    def as_record(self) -> np.ndarray:
        """The weights as a one-element numpy record array (merged into the kernels' settings)."""
        pairs = self.flat_items()
        rec = np.zeros(1, dtype=[(n, np.float64) for n, _ in pairs])
        rec[0] = tuple(v for _, v in pairs)
        return rec

    def record(self) -> Any:
        """The weights as one numpy record with attribute access, for the model functions on numpy."""
        return self.as_record().view(np.recarray)[0]


REWARD_PRESETS: dict[str, RewardWeights] = {
    "shaped": RewardWeights(),
    "progress": RewardWeights(progress=1.0, alignment=0.05, effort=0.01, success=100.0, failure=25.0, time=0.0,
                              potential=0.0),
    "guided": RewardWeights(progress=0.2),
}
"""Named reward weights: ``"shaped"`` (the default since the shaping change), ``"progress"`` (0.1.0's
reward: +1 per metre of progress, an alignment penalty near the trailer, +100 / -25 at the end) and
``"guided"``: ``"shaped"`` plus 0.2 per metre of progress, a term that is not potential-based. It gives a
failing policy that comes closer a higher value than one that keeps away (the slope that ``"shaped"``
leaves out, module docstring), at the price of the policy invariance; loading stays the only positive
return for starts within ~100 m: a failed episode from d0 metres returns at most -failure - Phi(s_0) +
0.2 d0 - time T <= -25 + 0.23 d0 (Phi(s_0) >= 20 - 0.08 d0, T >= 2 d0 steps at up to 5 m/s), a time-out
at most gamma W - Phi(s_0) + 0.2 d0 - time 2000 <= -30.2 + 0.28 d0."""


def resolve_reward(reward: RewardWeights | str | None) -> RewardWeights:
    """:class:`RewardWeights` from a preset name (:data:`REWARD_PRESETS`), an instance, or ``None`` (the
    ``"shaped"`` default); anything else is a ``ValueError`` naming it."""
    return resolve_preset(reward, REWARD_PRESETS, RewardWeights, "shaped", "reward", "reward_weights")


@model_function
def potential(lat: Any, head: Any, dist: Any, w: Any) -> Any:
    """Phi of a bow ``lat`` [m] off the trailer axis with heading error ``head`` [rad] at distance ``dist``
    [m] from the docking point (trailer frame; see the module docstring). In [0, ``w.w_potential``]."""
    k = w.w_alignment_share
    progress = 1.0 - fmin(dist, w.w_approach_range) / w.w_approach_range
    lined_up = exp(-dist / w.w_near_range - fabs(lat) / w.w_lateral_scale - fabs(head) / w.w_heading_scale)
    return w.w_potential * ((1.0 - k) * progress + k * lined_up)


@model_function
def step_reward(phi: Any, prev_dist: Any, dist: Any, lat: Any, head: Any, a0: Any, a1: Any, status: Any,
                w: Any) -> Any:
    """The reward of a step that took the bow from distance ``prev_dist`` with potential ``phi`` (before
    the step) to (``dist``, ``lat``, ``head``) with episode status ``status`` (:mod:`~atls_gym.trailer`
    codes), under the normalised action (``a0``, ``a1``)."""
    running = status == RUNNING
    # 0.1.0's terms first and in 0.1.0's order: the "progress" preset (no shaping, no time term) then gives
    # 0.1.0's rewards to the last bit (tests/test_trajectory_fixture.py).
    reward = w.w_progress * (prev_dist - dist) - w.w_effort * (a0 * a0 + a1 * a1)
    reward = reward - w.w_alignment * exp(-dist / 20.0) * (fabs(lat) + 5.0 * fabs(head))
    reward = reward + select(status == LOADED, w.w_success, select(running, 0.0, -w.w_failure))
    shaping = select(running, w.w_gamma * potential(lat, head, dist, w), 0.0) - phi
    return reward + (shaping - w.w_time)


def reward_settings(reward: RewardWeights) -> dict[str, float]:
    """The kernels' settings fields of ``reward`` (the ``w_`` names of :meth:`RewardWeights.flat_items`)."""
    return dict(reward.flat_items())
