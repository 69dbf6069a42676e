"""``atls evaluate`` and ``atls reproduce``."""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from typing import Any

from ..files import atomic_write_text
from ..localization import LOCALIZATION_MODES
from ..scenarios import SCENARIOS
from ..sensors import SENSOR_PRESETS
from .agents import agent_choices
from .campaign import CampaignSpec, check_campaign, run_campaign
from .stats import wilson_ci

__all__ = ["register", "parse_assignments", "REPORT_CAMPAIGNS"]


def parse_assignments(items: list[str] | None, what: str) -> dict[str, Any]:
    """``["key=value", ...]`` to a dict; values are JSON (``true``, ``6.0``, ``[1, 2, 0]``) or strings."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"{what} {item!r} must look like key=value")
        key, text = item.split("=", 1)
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out[key.strip()] = tuple(value) if isinstance(value, list) else value
    return out


def _progress_runner(spec: CampaignSpec, out: str, **kwargs: Any):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]}"), TimeRemainingColumn())
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task(f"{spec.agent} on {spec.scenario}", total=spec.episodes, rate="")
        state = {"ok": 0, "n": 0}

        def progress(done: int, total: int, row: dict[str, Any]) -> None:
            state["n"] += 1
            state["ok"] += bool(row["success"])
            bar.update(task, completed=done, rate=f"{state['ok']}/{state['n']} loaded")

        result = run_campaign(spec, out, progress=progress, **kwargs)
        bar.update(task, completed=spec.episodes)
    return result


def _print_summary(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="campaign summary")
    table.add_column("metric")
    table.add_column("value", justify="right")
    lo, hi = summary["ci95"]
    table.add_row("episodes", str(summary["episodes"]))
    table.add_row("success rate (Wilson 95 %)",
                  f"{summary['successes']}/{summary['episodes']} = {100 * (summary['success_rate'] or 0):.1f} % "
                  f"[{100 * lo:.1f}, {100 * hi:.1f}]")
    table.add_row("loaded on the first attempt", str(summary["successes_first_attempt"]))
    if summary["bailed_episodes"]:
        table.add_row("bailed, then loaded", f"{summary['loaded_after_bail']}/{summary['bailed_episodes']}")
    for reason, count in sorted(summary["failure_reasons"].items()):
        table.add_row(f"failed: {reason}", str(count))
    for key, label in (("lateral_error", "final lateral error [m]"), ("heading_error_deg", "final heading error [deg]"),
                       ("miss_distance", "miss at the trailer mouth [m]"), ("duration_s", "duration [s]"),
                       ("compute_median_ms", "compute per step, median [ms]"),
                       ("compute_p99_ms", "compute per step, p99 [ms]")):
        m = summary["metrics"][key]
        if m["count"]:
            table.add_row(escape(label), f"mean {m['mean']:.3g}, median {m['median']:.3g}")
    Console().print(table)


def _evaluate(args: argparse.Namespace) -> int:
    spec = CampaignSpec(agent=args.agent, scenario=args.scenario, episodes=args.episodes, seed=args.seed,
                        options=parse_assignments(args.option, "--option"),
                        agent_options=parse_assignments(args.agent_option, "--agent-option"), record=args.record,
                        localization=args.localization, sensors=args.sensors,
                        trailer=parse_assignments(args.trailer_option, "--trailer-option"))
    check_campaign(spec, workers=args.workers, backend=args.backend, address=args.address)   # before the bar
    start = time.perf_counter()
    try:
        result = _progress_runner(spec, args.out, workers=args.workers, backend=args.backend, address=args.address,
                                  resume=args.resume)
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished episodes are in {args.out}/episodes.csv; continue with --resume",
              file=sys.stderr)
        return 130
    _print_summary(result.summary)
    print(f"wrote {args.out}/episodes.csv, summary.json and plots in {time.perf_counter() - start:.0f} s")
    return 0


REPORT_CAMPAIGNS = {
    "paper40": dict(options={}, agent_options={"bail": False},
                    what="{n} trials like the paper's 40 (scenario 'paper': 50-120 m, any heading, ~6 m/s wind), "
                         "first attempt, no bail"),
    "no_anemometer": dict(options={"anemometer": False}, agent_options={"bail": False},
                          what="the same {n} starts with the anemometer off (the paper's ablation)"),
    "with_bail": dict(options={}, agent_options={"bail": True},
                      what="the same {n} starts with the bail mechanism (the paper's future work)"),
}


def _fmt(value: float | None, digits: int = 2) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


PAPER_FIRST_ATTEMPTS = (32, 40)
"""The paper's result: about 80 % of 40 first attempts loaded (section VI), i.e. 32 of 40."""


def write_report(results: dict[str, Any], out: str, seconds: float, episodes: int, sensors: str = "paper") -> str:
    """``REPORT.md``: the paper's numbers and ours side by side, with the figures, and whether our
    first-attempt success lies in the paper's Wilson 95 % interval (the fidelity check)."""
    p, na, wb = results["paper40"].summary, results["no_anemometer"].summary, results["with_bail"].summary

    def rate(s: dict[str, Any]) -> str:
        lo, hi = s["ci95"]
        return f"{100 * s['success_rate']:.0f} % ({s['successes']}/{s['episodes']}; 95 % CI {100 * lo:.0f}-{100 * hi:.0f} %)"

    k, n = PAPER_FIRST_ATTEMPTS
    paper_lo, paper_hi = wilson_ci(k, n)
    inside = paper_lo <= p["success_rate"] <= paper_hi
    m = p["metrics"]
    # The paper's ~2 m is how far the approaches that failed missed the trailer: the miss of those episodes.
    misses = [r["miss_distance"] for r in results["no_anemometer"].rows
              if not r["success"] and r["miss_distance"] is not None]
    missed = (statistics.fmean(misses), statistics.median(misses)) if misses else (None, None)
    lines = [
        "# ATLS in simulation: the paper's experiments reproduced",
        "",
        f"Generated by `atls reproduce --out {out} --episodes {episodes} --sensors {sensors}` on this project's "
        f"2-core machine ({seconds / 60:.0f} min for this invocation; a resumed campaign keeps the episodes "
        f"earlier runs wrote). Agent: the paper's planner as published "
        "(`mpc_agent.MPCAgent`, `MPCConfig(preset=\"paper\")`). Environment: `TrailerLoading-v0`, scenario "
        f"`paper`, `sensors=\"{sensors}\"`, the Kalman filter's estimate (`localization=\"kf\"`).",
        "",
        "| | paper (real boat, Lake Belleville, Oct. 2023) | ATLS-Gym (simulation) |",
        "|---|---|---|",
        f"| success, first attempt, no bail | 80 % of 40 trials ({k}/{n}; 95 % CI {100 * paper_lo:.0f}-"
        f"{100 * paper_hi:.0f} %), wind ~6 m/s (up to 11) | {rate(p)} |",
        f"| miss without the anemometer | ~2 m | {_fmt(missed[0])} m mean over the {len(misses)} failed "
        f"approaches (median {_fmt(missed[1])} m; every episode: "
        f"{_fmt(na['metrics']['miss_distance']['mean'])} m mean) off the axis at the trailer mouth; "
        f"success {rate(na)} |",
        f"| success with bail-and-retry | future work | {rate(wb)}; {_fmt(wb['metrics']['bails']['mean'])} bails "
        "per episode on average |",
        f"| localization error within 23 m (longitudinal / lateral / heading) | 0.58 m / 0.26 m / 2.3 deg | "
        f"{_fmt(m['loc_long_err_0_23']['mean'])} m / {_fmt(m['loc_lat_err_0_23']['mean'])} m / "
        f"{_fmt(m['loc_heading_err_deg_0_23']['mean'], 1)} deg |",
        f"| compute per re-plan | 0.15 s average (MATLAB, CasADi + IPOPT, i7-11800H) | median "
        f"{_fmt(m['compute_median_ms']['mean'], 1)} ms, p99 {_fmt(m['compute_p99_ms']['mean'], 1)} ms "
        "(per-episode values, averaged) |",
        "",
        f"**The fidelity check:** our first-attempt success {'lies' if inside else 'does not lie'} in the "
        f"paper's Wilson 95 % interval ({100 * paper_lo:.0f}-{100 * paper_hi:.0f} %)."
        + ("" if inside else " The planner is run as published and not tuned to the check. What the "
           "localization allows at the trailer's mouth explains most of it: `python benchmarks/localization.py` "
           "gives the share of lined-up approaches whose estimate puts the bow within the guide-ons' 0.30 m "
           "clearance there, with one error source removed at a time (README, \"Localization and the sensor "
           "presets\"); the paper itself writes that its localization accuracy \"is in line with a success "
           "probability of 68 %\" and that the boat did better."),
        "",
        "Campaigns:",
        "",
    ]
    for name, cfg in REPORT_CAMPAIGNS.items():
        s = results[name].summary
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(s["failure_reasons"].items())) or "none"
        lines.append(f"- `{name}/`: {cfg['what'].format(n=episodes)}. {rate(s)}. Failures: {reasons}.")
    lines += ["", "Figures (from `paper40/` unless noted):", "",
              "![trajectories](paper40/trajectory_examples.png)", "",
              "![all tracks](paper40/trajectories.png)", "",
              "![controls](paper40/controls.png)", "", "![wind](paper40/wind.png)", "",
              "![without the anemometer](no_anemometer/trajectories.png)", "",
              "![success vs wind](with_bail/success_vs_wind.png)", ""]
    path = os.path.join(out, "REPORT.md")
    atomic_write_text(path, "\n".join(lines))
    return path


REPORT_AGENT_OPTIONS = {"preset": "paper", "step_budget": None}
"""The planner of every ``atls reproduce`` campaign: the paper's, without the wall-clock deadline, so that the
fidelity check gives the same figures on a loaded machine as on an idle one (with the deadline, a solve
that a busy core slows past 80 ms changes the episode)."""


def _reproduce(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    results = {}
    for name, cfg in REPORT_CAMPAIGNS.items():
        spec = CampaignSpec(agent="mpc", scenario="paper", episodes=args.episodes, seed=args.seed,
                            options=cfg["options"], agent_options={**REPORT_AGENT_OPTIONS, **cfg["agent_options"]},
                            sensors=args.sensors)
        results[name] = _progress_runner(spec, os.path.join(args.out, name), workers=args.workers,
                                         backend="local", resume=True)
    path = write_report(results, args.out, time.perf_counter() - start, args.episodes, args.sensors)
    print(f"wrote {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from ..cli import non_negative_int, positive_int

    p = subparsers.add_parser("evaluate", help="run an agent on seeded episodes: CSV, summary, plots",
                              description="Run an agent on seeded episodes (episode k: seed --seed + k) and write "
                                          "episodes.csv, summary.json and the plots to --out.")
    p.add_argument("--agent", required=True, help=agent_choices())
    p.add_argument("--scenario", default="paper", choices=tuple(SCENARIOS), help="episode starts and wind")
    p.add_argument("--episodes", type=positive_int, default=20, help="number of episodes")
    p.add_argument("--seed", type=non_negative_int, default=0, help="episode k is reset with seed S + k")
    p.add_argument("--workers", type=positive_int, default=1, help="parallel episodes (processes or Ray actors)")
    p.add_argument("--backend", default="local", choices=("local", "ray"),
                   help="local: a process pool; ray: Ray actors (the cluster extra)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start Ray locally)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--record", action="store_true", help="write each episode's actions for `atls replay`")
    p.add_argument("--resume", action="store_true", help="continue the campaign in --out")
    p.add_argument("--option", action="append", metavar="KEY=VALUE",
                   help="reset option for every episode, e.g. anemometer=false (repeatable)")
    p.add_argument("--agent-option", action="append", metavar="KEY=VALUE",
                   help="agent configuration, e.g. bail=false for mpc (repeatable)")
    p.add_argument("--localization", default="kf", choices=LOCALIZATION_MODES,
                   help="what the agent observes: the Kalman filter (kf), the raw sensors or the truth")
    p.add_argument("--trailer-option", action="append", metavar="KEY=VALUE",
                   help="trailer geometry (TrailerParams field), e.g. flare_width=0.3 (repeatable)")
    p.add_argument("--sensors", default="paper", choices=tuple(SENSOR_PRESETS),
                   help="the sensor suite: 'paper' (default, calibrated to the paper) or 'degraded' (the previous default)")
    p.set_defaults(func=_evaluate)
    r = subparsers.add_parser("reproduce", help="the paper's experiments in simulation, with REPORT.md",
                              description="Run the paper's three 40-trial campaigns with the planner and write "
                                          "REPORT.md with the figures to --out (resumes what is there).")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--episodes", type=positive_int, default=40, help="episodes per campaign (the paper: 40)")
    r.add_argument("--seed", type=non_negative_int, default=0, help="episode k is reset with seed S + k")
    r.add_argument("--workers", type=positive_int, default=2, help="parallel episodes")
    r.add_argument("--sensors", default="paper", choices=tuple(SENSOR_PRESETS),
                   help="the sensor suite: 'paper' (default, calibrated to the paper) or 'degraded' (the previous default)")
    r.set_defaults(func=_reproduce)
