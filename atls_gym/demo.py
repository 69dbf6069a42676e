"""``atls demo``: one episode of an agent (the paper's planner by default), its picture, plots and results.

This is what ``make demo`` runs. It is a one-episode evaluation campaign (:mod:`atls_gym.evaluation`)
plus a rendered picture. Outputs in ``--out``: ``episode.png`` (top-down rendering of the last frame
with the track), ``results.json`` (the episode's outcome and metrics), and the campaign's
``trajectory_examples.png``, ``controls.png``, ``wind.png``, ``episodes.csv``, ``summary.json``.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from .envs.trailer_loading import load_params
from .files import atomic_write_json
from .evaluation.campaign import CampaignSpec, run_campaign
from .render import Renderer
from .scenarios import SCENARIOS
from .trailer import TrailerParams

__all__ = ["register"]

_CAMPAIGN_FILES = ("episodes.csv", "campaign.json", "summary.json")


def main(args: argparse.Namespace) -> int:
    if args.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {args.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    if args.agent not in ("mpc", "random"):
        raise ValueError(f"unknown agent {args.agent!r}; choose 'mpc' or 'random'")
    os.makedirs(args.out, exist_ok=True)
    for name in _CAMPAIGN_FILES:  # a demo is one fresh episode, not a campaign to resume
        path = os.path.join(args.out, name)
        if os.path.exists(path):
            os.remove(path)
    spec = CampaignSpec(agent=args.agent, scenario=args.scenario, episodes=1, seed=args.seed)
    result = run_campaign(spec, args.out)
    row = result.rows[0]
    with np.load(os.path.join(args.out, "series", f"episode_{args.seed}.npz")) as s:
        track = np.column_stack([s["x"], s["y"]])
        pose = (float(s["x"][-1]), float(s["y"][-1]), float(s["psi"][-1]))
        wind = (float(s["wind_speed"][-1]), float(s["wind_from"][-1]))
    outcome = "loaded" if row["success"] else f"not loaded ({row['failure_reason']})"
    frame = Renderer(load_params(None), TrailerParams()).frame(
        [pose], [track], wind, title=f"{args.agent} agent, scenario {args.scenario!r}, seed {args.seed}: {outcome} "
                                     f"after {row['duration_s']:.1f} s")
    from matplotlib.image import imsave

    path = os.path.join(args.out, "episode.png")
    tmp = f"{path}.tmp-{os.getpid()}.png"
    imsave(tmp, frame)
    os.replace(tmp, path)
    atomic_write_json(os.path.join(args.out, "results.json"), row)
    print(f"{args.agent} agent on {args.scenario!r} (seed {args.seed}): {outcome} after {row['duration_s']:.1f} s; "
          f"final errors: longitudinal {row['longitudinal_error']:.2f} m, lateral {row['lateral_error']:.2f} m, "
          f"heading {row['heading_error_deg']:.1f} deg; compute per step median {row['compute_median_ms']:.1f} ms")
    print(f"wrote {args.out}/episode.png, results.json, trajectory_examples.png, controls.png, wind.png")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from .cli import non_negative_int

    p = subparsers.add_parser("demo", help="run one episode and write its picture, plots and results",
                              description="Run one episode and write episode.png, results.json and the "
                                          "campaign plots to --out.")
    p.add_argument("--agent", default="mpc", choices=("mpc", "random"),
                   help="mpc (the paper's planner) or random")
    p.add_argument("--scenario", default="paper", choices=tuple(SCENARIOS), help="episode start and wind")
    p.add_argument("--seed", type=non_negative_int, default=0, help="episode seed")
    p.add_argument("--out", default="results/demo", help="output directory")
    p.set_defaults(func=main)
