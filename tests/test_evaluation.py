"""Campaigns: statistics, CSV append and resume, local vs Ray, records, argument errors."""

import csv
import json
import math
import os

import numpy as np
import pytest

from atls_gym.cli import main
from atls_gym.evaluation import iqm, wilson_ci
from atls_gym.evaluation.stats import iqm_bootstrap_ci, success_floor
from atls_gym.evaluation.campaign import CampaignSpec, read_rows, run_campaign, summarize
from atls_gym.evaluation.episode import CSV_FIELDS
from atls_gym.record import read_episode


def wilson_formula(k, n, z=1.959963984540054):
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * math.sqrt(k * (n - k) / n + z * z / 4)
    return centre - half, centre + half


@pytest.mark.parametrize("k,n", [(32, 40), (0, 10), (10, 10), (190, 200), (1, 3)])
def test_wilson_interval_matches_the_formula(k, n):
    assert wilson_ci(k, n) == pytest.approx(wilson_formula(k, n), abs=1e-9)


def test_the_summary_counts_bailed_episodes_and_the_retry_that_loaded():
    def row(seed, success, bails, reason=""):
        return {**dict.fromkeys(CSV_FIELDS), "seed": seed, "success": success, "bails": bails, "failure_reason": reason}

    rows = [row(0, True, 0), row(1, True, 1), row(2, False, 2, "timeout"), row(3, True, 2), row(4, False, 0, "grounded")]
    s = summarize(rows)
    assert (s["successes"], s["successes_first_attempt"]) == (3, 1)
    assert (s["bailed_episodes"], s["loaded_after_bail"], s["bail_conversion"]) == (3, 2, pytest.approx(2 / 3))
    assert s["loaded_by_retry"] == {0: 1, 1: 1, 2: 1}
    assert summarize([row(0, True, 0)])["bail_conversion"] is None   # no bail: no rate to give


@pytest.mark.parametrize("k, n, episodes", [(108, 200, 10), (194, 200, 10), (66, 200, 40), (0, 200, 10),
                                             (200, 200, 10)])
def test_success_floor_is_the_binomial_1_percent_quantile_at_the_wilson_lower_bound(k, n, episodes):
    from math import comb

    lo = wilson_formula(k, n)[0]
    cdf = [sum(comb(episodes, i) * lo ** i * (1 - lo) ** (episodes - i) for i in range(m + 1))
           for m in range(episodes + 1)]
    floor = success_floor(k, n, episodes)
    assert floor == next(m for m in range(episodes + 1) if cdf[m] >= 0.01)   # the smallest m: P(X <= m) >= 1 %
    assert floor == 0 or cdf[floor - 1] < 0.01                                # below it: under 1 %
    with pytest.raises(ValueError, match="episodes must be a positive integer, got 0"):
        success_floor(k, n, 0)
    with pytest.raises(ValueError, match="alpha must lie in"):
        success_floor(k, n, episodes, alpha=1.0)


def test_wilson_known_value_and_errors():
    lo, hi = wilson_ci(32, 40)         # the paper's 80 % of 40 trials
    assert (round(lo, 3), round(hi, 3)) == (0.652, 0.895)
    with pytest.raises(ValueError, match="trials"):
        wilson_ci(1, 0)
    with pytest.raises(ValueError, match="successes"):
        wilson_ci(5, 4)


def test_iqm():
    assert iqm([1, 2, 3, 4, 100, 5, 6, 7]) == pytest.approx(4.5)


def test_iqm_bootstrap_ci_is_stratified_by_task():
    # Equal runs: no spread, the interval is the point.
    assert iqm_bootstrap_ci([[0.5, 0.9]] * 3) == pytest.approx((0.7, 0.7, 0.7))
    # One task, runs 0 and 1: replicates are IQMs of 0/1 draws; by hand with the same generator.
    scores = np.array([0.0, 1.0, 1.0, 1.0])
    point, lo, hi = iqm_bootstrap_ci(scores, reps=500, seed=3)
    picks = np.random.default_rng(3).integers(0, 4, size=(500, 4, 1))
    reps = [iqm(scores[p[:, 0]]) for p in picks]
    assert point == 1.0 and (lo, hi) == pytest.approx(tuple(np.percentile(reps, [2.5, 97.5])))
    assert lo < hi <= 1.0
    # Stratified: each replicate draws runs within each task (column), never across them.
    two = np.array([[0.0, 10.0], [1.0, 20.0], [0.5, 30.0]])
    _, lo2, hi2 = iqm_bootstrap_ci(two, reps=300, seed=0)
    picks = np.random.default_rng(0).integers(0, 3, size=(300, 3, 2))
    reps = [iqm([two[p[j, t], t] for j in range(3) for t in range(2)]) for p in picks]
    assert (lo2, hi2) == pytest.approx(tuple(np.percentile(reps, [2.5, 97.5])))
    for bad in ([], [[np.nan]]):
        with pytest.raises(ValueError, match="scores"):
            iqm_bootstrap_ci(bad)
    with pytest.raises(ValueError, match="reps"):
        iqm_bootstrap_ci([1.0], reps=0)


SPEC = dict(agent="random", scenario="calm", seed=10)


def test_append_and_resume_after_an_interruption(tmp_path):
    out = str(tmp_path / "camp")
    full = run_campaign(CampaignSpec(episodes=3, **SPEC), str(tmp_path / "full"), plots=False)
    # an interrupted run: two episodes done, then killed in the middle of writing the third row
    run_campaign(CampaignSpec(episodes=2, **SPEC), out, plots=False)
    with open(os.path.join(out, "episodes.csv"), "a") as fh:
        fh.write("12,calm,random,-50.0,3.0")          # a partial line, no newline
    with pytest.raises(ValueError, match="--resume"):
        run_campaign(CampaignSpec(episodes=3, **SPEC), out, plots=False)
    with pytest.raises(ValueError, match="another campaign"):
        run_campaign(CampaignSpec(episodes=3, agent="random", scenario="paper", seed=10), out, resume=True,
                     plots=False)
    seen = []  # resuming with 3 episodes extends the 2-episode campaign
    resumed = run_campaign(CampaignSpec(episodes=3, **SPEC), out, resume=True, plots=False,
                           progress=lambda done, total, row: seen.append(row["seed"]))
    assert seen == [12]                              # only the missing episode ran
    assert [r["seed"] for r in resumed.rows] == [10, 11, 12]
    for a, b in zip(resumed.rows, full.rows):
        assert {k: v for k, v in a.items() if not k.startswith("compute")} == \
               {k: v for k, v in b.items() if not k.startswith("compute")}
    s = resumed.summary
    assert s["episodes"] == 3 and s["successes"] == 0 and s["ci95"] == list(wilson_ci(0, 3))
    with open(os.path.join(out, "episodes.csv")) as fh:
        assert len(list(csv.reader(fh))) == 4


def test_local_pool_and_ray_give_the_same_summary(tmp_path):
    pytest.importorskip("ray", reason="optional extra 'cluster' (Ray): pip install -e '.[cluster]'")
    import ray
    spec = CampaignSpec(episodes=4, **SPEC)
    local = run_campaign(spec, str(tmp_path / "local"), workers=2, plots=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_campaign(spec, str(tmp_path / "ray"), workers=2, backend="ray", plots=False)
    finally:
        ray.shutdown()

    def strip(summary):
        return {k: v for k, v in summary.items() if k != "metrics"} | {
            "metrics": {k: v for k, v in summary["metrics"].items() if not k.startswith("compute")}}
    assert strip(local.summary) == strip(remote.summary)


def test_evaluate_cli_records_replayable_episodes(tmp_path, capsys):
    out = tmp_path / "rec"
    assert main(["evaluate", "--agent", "random", "--scenario", "calm", "--episodes", "2", "--out", str(out),
                 "--record", "--option", "initial_pose=[-250, 0, 3.1416]"]) == 0
    rows = read_rows(str(out / "episodes.csv"))
    assert [r["failure_reason"] for r in rows] == ["out_of_bounds"] * 2
    ep = read_episode(out / "records" / "episode_0.jsonl")
    assert len(ep) == 1 and ep.meta["seed"] == 0 and ep.outcome["failure_reason"] == "out_of_bounds"
    for name in ("summary.json", "trajectories.png", "controls.png", "wind.png", "success_vs_wind.png"):
        assert (out / name).exists(), name


@pytest.mark.parametrize("argv,match", [
    (["--agent", "dqn"], "unknown agent 'dqn'; choose mpc, random"),
    (["--agent", "sac:/nonexistent/model.zip"], "/nonexistent/model.zip"),
    (["--agent", "random", "--scenario", "hurricane"], "invalid choice: 'hurricane' (choose from 'paper'"),
    (["--agent", "random", "--option", "windy"], "key=value"),
    (["--agent", "random", "--option", "wind_speed=-3"], "wind_speed"),
    # checked before the workers start (their start-up errors would reach the campaign garbled)
    (["--agent", "random", "--agent-option", "foo=1", "--workers", "2"], "apply to the mpc agent only"),
    (["--agent", "mpc", "--agent-option", "nosuch=1", "--workers", "2"], "unknown MPCConfig field(s): nosuch"),
    (["--agent", "foo:rl_agents/models/sac_clone_paper", "--workers", "2"], "unknown algorithm 'foo'"),
])
def test_bad_arguments_give_clear_errors(tmp_path, capsys, argv, match):
    assert main(["evaluate", "--episodes", "1", "--out", str(tmp_path / "x"), *argv]) == 2
    assert match in capsys.readouterr().err


def test_success_by_wind_bins_every_episode():
    from atls_gym.evaluation.plots import success_by_wind

    rows = [{"wind_mean_speed": w, "success": s} for w, s in ((4.0, True), (4.0, False), (0.5, True), (7.9, True))]
    bins = success_by_wind(rows)
    assert [(c, n, k) for c, n, k, _, _ in bins] == [(1.0, 1, 1), (5.0, 2, 1), (7.0, 1, 1)]
    assert sum(n for _, n, *_ in bins) == len(rows)   # a wind on a bin edge (4.0, the largest even) is kept


def test_recorded_options_keep_their_json_types(tmp_path):
    from atls_gym.evaluation.episode import _json_value

    assert _json_value(False) is False and _json_value((-50, 3, np.float64(0.1))) == [-50, 3, 0.1]


def test_a_model_path_may_leave_off_zip_as_load_agent_allows():
    from atls_gym.evaluation.agents import check_agent

    check_agent("sac:rl_agents/models/sac_clone_paper/model")
    with pytest.raises(ValueError, match="cannot read the model file"):
        check_agent("sac:rl_agents/models/sac_clone_paper/nothing")


def test_trained_models_without_the_rl_extra_are_a_clear_error(tmp_path, capsys, monkeypatch):
    import sys

    from atls_gym.evaluation.agents import find_agent_kind
    from rl_agents import ALGOS

    # rl_agents registers the algorithms it has (pyproject.toml's atls.agents), without the rl extra
    assert all(find_agent_kind(f"{algo}:x").prefixes == tuple(ALGOS) for algo in ALGOS)
    monkeypatch.setitem(sys.modules, "rl_agents.agent", None)  # as on an install without the rl extra
    assert main(["evaluate", "--agent", "sac:rl_agents/models/sac_clone_paper", "--episodes", "1",
                 "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "is a trained model, which needs the rl extra" in err and "cannot read the model file" not in err
    assert main(["evaluate", "--agent", "foo:bar", "--episodes", "1", "--out", str(tmp_path / "y")]) == 2
    assert "unknown algorithm 'foo'" in capsys.readouterr().err


def test_campaign_localization_and_trailer_reach_the_env_and_are_checked(tmp_path):
    from atls_gym.evaluation import campaign
    campaign._init_worker(CampaignSpec(agent="random", scenario="calm", episodes=1, seed=0, localization="truth",
                                       trailer={"flare_width": 0.3}).to_json())
    env = campaign._WORKER["env"].unwrapped
    assert env.localization == "truth" and env.trailer.flare_width == 0.3
    with pytest.raises(ValueError, match="unknown localization 'gps'; choose one of kf, raw, truth"):
        CampaignSpec(agent="random", scenario="calm", episodes=1, seed=0, localization="gps")
    with pytest.raises(ValueError, match="unknown trailer option.* flare"):
        CampaignSpec(agent="random", scenario="calm", episodes=1, seed=0, trailer={"flair": 0.3})
    with pytest.raises(ValueError, match="flare_width"):
        CampaignSpec(agent="random", scenario="calm", episodes=1, seed=0, trailer={"flare_width": -1.0})
    # a campaign.json written before the field existed resumes as the Kalman-filter campaign it was
    out = tmp_path / "old"
    spec = CampaignSpec(agent="random", scenario="calm", episodes=1, seed=0,
                        options={"initial_pose": [-250.0, 0.0, math.pi]})  # bow beyond 250 m
    run_campaign(spec, str(out), plots=False)
    saved = json.loads((out / "campaign.json").read_text())
    del saved["localization"], saved["trailer"]
    (out / "campaign.json").write_text(json.dumps(saved))
    run_campaign(CampaignSpec(**{**spec.to_json(), "episodes": 2}), str(out), resume=True, plots=False)
    assert len(read_rows(str(out / "episodes.csv"))) == 2


def test_localization_error_is_measured_in_the_ego_frame_like_the_paper():
    """The campaign's 0-23 m localization errors are the paper's Fig. 7 quantities: an estimate turned
    about the docking point errs only in the relative heading; a shifted one errs in position too."""
    import numpy as np

    from atls_gym.evaluation.episode import _localization_near
    from atls_gym.params import PREMIER_INTRIGUE as P

    n = 50
    true = np.zeros((n, 6))
    true[:, 0] = np.linspace(-20.0, -2.0, n) - P.bow_offset
    turn = math.radians(2.0)
    c, s = math.cos(turn), math.sin(turn)
    turned = true.copy()
    turned[:, 0], turned[:, 1] = c * true[:, 0] - s * true[:, 1], s * true[:, 0] + c * true[:, 1]
    turned[:, 2] = turn
    lon, lat, head = _localization_near(true, turned, P)
    assert lon < 1e-9 and lat < 1e-9 and head == pytest.approx(2.0)
    shifted = true.copy()
    shifted[:, 1] += 0.3
    lon, lat, head = _localization_near(true, shifted, P)
    assert lat == pytest.approx(0.3) and lon < 1e-9 and head == 0.0
    assert _localization_near(true - [100.0, 0, 0, 0, 0, 0], true, P) == (None, None, None)


@pytest.mark.slow
@pytest.mark.usefixtures("compiled_planner")
def test_reproduce_writes_the_report_its_figures_and_the_papers_numbers_beside_ours(tmp_path, capsys):
    """``atls reproduce`` with 2 episodes per campaign: every campaign run on the same seeds, REPORT.md with
    every figure it shows written, and each of the paper's figures (80 % of 40 first attempts, ~2 m miss
    without the anemometer, 0.15 s per re-plan) in the same table row as ours, taken from summary.json."""
    import re

    from atls_gym.evaluation.cli import REPORT_CAMPAIGNS

    out = tmp_path / "reproduce"
    # Seeds 14 and 15: starts that ended in 60-70 s in all three campaigns of docs/reproduce (the test's
    # cost is the episodes' length; a time-out is 200 s). In process: the session's compiled planner.
    assert main(["reproduce", "--out", str(out), "--episodes", "2", "--seed", "14", "--workers", "1"]) == 0
    report = (out / "REPORT.md").read_text()
    assert f"wrote {out / 'REPORT.md'}" in capsys.readouterr().out
    summaries = {name: json.loads((out / name / "summary.json").read_text()) for name in REPORT_CAMPAIGNS}
    for name in REPORT_CAMPAIGNS:
        assert summaries[name]["episodes"] == 2
        assert [r["seed"] for r in read_rows(str(out / name / "episodes.csv"))] == [14, 15]
        options = json.loads((out / name / "campaign.json").read_text())["agent_options"]
        assert options["preset"] == "paper" and options["step_budget"] is None   # load-independent figures
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert {f.split("/")[0] for f in figures} == set(REPORT_CAMPAIGNS)    # figures of every campaign
    for rel in figures:
        data = (out / rel).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, rel
    rows = {cells[1].strip(): (cells[2].strip(), cells[3].strip())
            for cells in (line.split("|") for line in report.splitlines()) if len(cells) == 5}
    p, na, wb = summaries["paper40"], summaries["no_anemometer"], summaries["with_bail"]
    paper, ours = rows["success, first attempt, no bail"]
    assert paper.startswith("80 % of 40 trials")
    assert ours.startswith(f"{100 * p['success_rate']:.0f} % ({p['successes']}/2;")
    paper, ours = rows["miss without the anemometer"]
    assert paper == "~2 m"
    misses = [r["miss_distance"] for r in read_rows(str(out / "no_anemometer" / "episodes.csv"))
              if not r["success"] and r["miss_distance"] is not None]   # the paper's miss: of the failed approaches
    assert ours.startswith(f"{sum(misses) / len(misses):.2f} m mean over the {len(misses)} failed" if misses
                           else "n/a m mean over the 0 failed") and f"({na['successes']}/2;" in ours
    paper, ours = rows["success with bail-and-retry"]
    assert paper == "future work" and ours.startswith(f"{100 * wb['success_rate']:.0f} % ({wb['successes']}/2;")
    paper, ours = rows["localization error within 23 m (longitudinal / lateral / heading)"]
    assert paper == "0.58 m / 0.26 m / 2.3 deg"
    loc = p["metrics"]["loc_long_err_0_23"]["mean"]
    assert ours.startswith("n/a m / " if loc is None else f"{loc:.2f} m / ")
    paper, ours = rows["compute per re-plan"]
    assert paper.startswith("0.15 s average")
    assert ours.startswith(f"median {p['metrics']['compute_median_ms']['mean']:.1f} ms")


def test_miss_distance_is_taken_at_the_mouth_or_where_a_short_bow_came_closest() -> None:
    """The paper's ~2 m anemometer-off miss: at the mouth's line when the bow reaches it, else at the bow's
    closest approach to that line (a boat aground beside the trailer), and none for a boat that never came
    near the trailer."""
    from atls_gym.evaluation.episode import _miss_distance
    from atls_gym.params import PREMIER_INTRIGUE as p
    from atls_gym.trailer import TrailerParams

    t = TrailerParams()

    def bows(bow_x: np.ndarray, bow_y: np.ndarray) -> np.ndarray:   # heading 0: the CG bow_offset behind the bow
        return np.column_stack([bow_x - p.bow_offset, bow_y, np.zeros_like(bow_x)])

    x = np.linspace(-40.0, -t.length + 3.0, 200)
    crossing = bows(x, np.where(x >= -t.length, 0.4, 1.5))            # 0.4 m off once it is at the line
    assert _miss_distance(crossing, p, t) == pytest.approx(0.4)
    x = np.concatenate([np.linspace(-40.0, -t.length - 0.6, 100), np.linspace(-t.length - 0.6, -30.0, 50)])
    y = np.concatenate([np.linspace(-3.0, 1.8, 100), np.full(50, 1.8)])
    aground = bows(x, y)                                              # stops 0.6 m short, 1.8 m off, backs out
    assert _miss_distance(aground, p, t) == pytest.approx(1.8)
    far = bows(np.linspace(-60.0, -2.0 * t.length - 0.5, 50), np.full(50, 1.0))
    assert _miss_distance(far, p, t) is None
    assert _miss_distance(np.zeros((0, 3)), p, t) is None
