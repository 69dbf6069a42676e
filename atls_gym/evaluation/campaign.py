"""Campaigns: one agent, one scenario, N seeded episodes, on a local process pool or on Ray.

Episode ``k`` of a campaign with ``seed=S`` is reset with seed ``S + k``, whatever the backend, the number
of workers or the order in which episodes finish: the same campaign gives the same episodes everywhere
(the compute-time columns excepted). Each finished episode is appended to ``episodes.csv`` at once and
flushed to disk, so an interrupted campaign (Ctrl-C, kill) keeps every finished episode and ``resume``
runs only the missing ones.

A campaign holds an ``fcntl`` lock on ``campaign.lock`` in its directory while it runs, so a second run
there is refused instead of appending duplicate rows; the kernel drops the lock when the process ends,
however it ends. Local pool workers die with the campaign process (a parent-death signal on Linux, a
watcher thread elsewhere), so a killed campaign leaves no worker behind.
"""

from __future__ import annotations

import contextlib
import csv
import ctypes
import fcntl
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Iterator

import gymnasium as gym
import numpy as np

from .. import ENV_ID
from ..files import atomic_write_json
from ..extras import require_extra
from ..localization import LOCALIZATION_MODES
from ..scenarios import get_scenario, sample_start
from ..sensors import SENSOR_PRESETS
from ..trailer import TrailerParams
from .agents import check_agent, make_agent
from .episode import CSV_FIELDS, run_evaluation_episode
from .stats import metric_stats, wilson_ci

__all__ = ["CampaignSpec", "CampaignResult", "check_campaign", "run_campaign", "read_rows", "summarize",
           "campaign_lock", "die_with_parent"]

_METRICS = ("longitudinal_error", "lateral_error", "heading_error_deg", "miss_distance", "min_clearance",
            "duration_s", "bails", "wind_mean_speed", "wind_max_speed", "loc_long_err_0_23", "loc_lat_err_0_23",
            "loc_heading_err_deg_0_23", "compute_median_ms", "compute_p99_ms")


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign runs; saved as ``campaign.json`` so that ``resume`` checks it is the same one."""

    agent: str
    scenario: str
    episodes: int
    seed: int
    options: dict[str, Any] = field(default_factory=dict)
    agent_options: dict[str, Any] = field(default_factory=dict)
    record: bool = False
    localization: str = "kf"
    trailer: dict[str, Any] = field(default_factory=dict)
    sensors: str = "paper"
    """A sensor preset of :data:`~atls_gym.sensors.SENSOR_PRESETS`."""

    def __post_init__(self) -> None:
        if self.sensors not in SENSOR_PRESETS:
            raise ValueError(f"unknown sensors preset {self.sensors!r}; choose one of {', '.join(SENSOR_PRESETS)}")
        # Every check a worker's env would make, here: a bad campaign fails before it writes anything.
        scenario = get_scenario(self.scenario)
        sample_start(np.random.default_rng(0), scenario, self.options or None)   # the reset options
        if self.localization not in LOCALIZATION_MODES:
            raise ValueError(f"unknown localization {self.localization!r}; choose one of "
                             f"{', '.join(LOCALIZATION_MODES)}")
        unknown = sorted(set(self.trailer) - {f.name for f in fields(TrailerParams)})
        if unknown:
            raise ValueError(f"unknown trailer option(s) {', '.join(unknown)}; TrailerParams has "
                             f"{', '.join(f.name for f in fields(TrailerParams))}")
        self.trailer_params()  # a bad value raises here, naming the field
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"episodes must be a positive integer, got {self.episodes!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")

    def trailer_params(self) -> TrailerParams:
        """The campaign's trailer: the defaults with the ``trailer`` fields replaced."""
        return TrailerParams(**self.trailer)

    def to_json(self) -> dict[str, Any]:
        return {"agent": self.agent, "scenario": self.scenario, "episodes": self.episodes, "seed": self.seed,
                "options": self.options, "agent_options": self.agent_options, "record": self.record,
                "localization": self.localization, "trailer": self.trailer, "sensors": self.sensors}


@dataclass
class CampaignResult:
    """The summary (as in ``summary.json``) and the rows of a finished campaign."""

    summary: dict[str, Any]
    rows: list[dict[str, Any]]
    out: str


# ---------------------------------------------------------------------------------------------- workers
_WORKER: dict[str, Any] = {}

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _watch_parent(parent: int, period: float = 0.2) -> None:
    while os.getppid() == parent:
        time.sleep(period)
    os._exit(1)


def die_with_parent(parent: int) -> None:
    """End this process when process ``parent`` (its parent) ends, even by ``kill -9``.

    A pool worker otherwise outlives a killed campaign, blocked on a pipe nobody reads (~400 MB each with
    the planner). On Linux the kernel sends SIGKILL on the parent's death (``prctl(PR_SET_PDEATHSIG)``:
    it fires when the thread that started the worker ends, here the campaign's, which runs the pool);
    elsewhere a daemon thread polls the parent's pid.
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
        if armed:
            if os.getppid() != parent:  # it died before the signal was armed
                os._exit(1)
            return
    threading.Thread(target=_watch_parent, args=(parent,), name="watch-parent", daemon=True).start()


def _init_pool_worker(spec_json: dict[str, Any], parent: int) -> None:
    die_with_parent(parent)
    _init_worker(spec_json)


def _init_worker(spec_json: dict[str, Any]) -> None:
    """Build the env and the agent once per worker process (the planner's NLP takes a while to build)."""
    spec = CampaignSpec(**spec_json)
    env = gym.make(ENV_ID, scenario=spec.scenario, localization=spec.localization,
                   trailer=spec.trailer_params(), sensors=spec.sensors)
    _WORKER.update(spec=spec, env=env, agent=make_agent(spec.agent, env, spec.agent_options))


def _run_one(seed: int, record_dir: str | None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    spec: CampaignSpec = _WORKER["spec"]
    record_path = os.path.join(record_dir, f"episode_{seed}.jsonl") if record_dir else None
    return run_evaluation_episode(_WORKER["agent"], _WORKER["env"], seed, scenario=spec.scenario,
                                  agent_name=spec.agent, options=spec.options or None, record_path=record_path)


def _local_results(spec: CampaignSpec, seeds: list[int], workers: int, record_dir: str | None) -> Iterator:
    if workers == 1:
        _init_worker(spec.to_json())
        for seed in seeds:
            yield _run_one(seed, record_dir)
        return
    # spawn: numba, CasADi and torch do not like to be forked with threads running
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_pool_worker,
                             initargs=(spec.to_json(), os.getpid())) as pool:
        pending = {pool.submit(_run_one, seed, record_dir) for seed in seeds}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield fut.result()
        finally:
            for fut in pending:
                fut.cancel()


def _ray_results(spec: CampaignSpec, seeds: list[int], workers: int, record_dir: str | None,
                 address: str | None) -> Iterator:
    try:
        import ray
        from ray.util import ActorPool
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ValueError('the ray backend needs Ray: pip install "atls-gym[cluster]"') from exc
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)

    @ray.remote
    class EpisodeWorker:
        def __init__(self, spec_json: dict[str, Any]) -> None:
            _init_worker(spec_json)

        def run(self, seed: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
            return _run_one(seed, record_dir)

    try:
        pool = ActorPool([EpisodeWorker.remote(spec.to_json()) for _ in range(max(1, min(workers, len(seeds))))])
        yield from pool.map_unordered(lambda actor, seed: actor.run.remote(seed), seeds)
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------- files
def read_rows(csv_path: str) -> list[dict[str, Any]]:
    """The rows of an ``episodes.csv``, typed; a last line cut short by a kill is ignored.

    :raises ValueError: a malformed file, in one line naming the file and the line: not UTF-8 text, other
        columns, a row with too few or too many fields, a value that does not parse, a seed that appears
        twice (one row per episode: a duplicate would be counted twice in the summary).
    """
    if not os.path.exists(csv_path):
        return []
    with open(csv_path, "rb") as fh:
        data = fh.read()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]   # the kill came mid-line: that episode is not finished
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ValueError(f"{csv_path}, line {line}: not UTF-8 text (byte {data[exc.start]:#04x}); "
                         f"not an episodes.csv, or damaged") from None
    lines = [line.rstrip("\r") for line in text.split("\n")[:-1]]
    if not lines:
        return []
    header = _csv_line(csv_path, 1, lines[0])
    if sorted(header) != sorted(CSV_FIELDS):
        raise ValueError(f"{csv_path}, line 1: columns {_short(header)} are not those of an episodes.csv")
    rows: list[dict[str, Any]] = []
    first_line: dict[int, int] = {}
    for number, line in enumerate(lines[1:], start=2):
        values = _csv_line(csv_path, number, line)
        if len(values) != len(header):
            raise ValueError(f"{csv_path}, line {number}: {len(values)} fields, expected {len(header)} "
                             f"({_short(values)})")
        row = {key: _parse(csv_path, number, key, value) for key, value in zip(header, values)}
        if row["seed"] in first_line:
            raise ValueError(f"{csv_path}, line {number}: seed {row['seed']} again (first on line "
                             f"{first_line[row['seed']]}); one row per episode: delete one of them")
        first_line[row["seed"]] = number
        rows.append(row)
    return rows


def _short(values: list[str], limit: int = 160) -> str:
    text = repr(values)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _csv_line(csv_path: str, number: int, line: str) -> list[str]:
    if any(c < " " for c in line):  # (the writer's values never hold one: binary junk)
        raise ValueError(f"{csv_path}, line {number}: a control character in {line[:80]!r}")
    try:
        fields_ = next(csv.reader([line], strict=True), [])
    except csv.Error as exc:
        raise ValueError(f"{csv_path}, line {number}: not a CSV row ({exc}): {line[:80]!r}") from None
    if not fields_:
        raise ValueError(f"{csv_path}, line {number}: an empty line")
    return fields_


def _parse(csv_path: str, number: int, key: str, value: str) -> Any:
    if key in ("scenario", "agent", "failure_reason"):
        return value
    if key in ("success", "anemometer"):
        if value not in ("True", "False"):
            raise ValueError(f"{csv_path}, line {number}: {key} must be True or False, got {value!r}")
        return value == "True"
    if value == "" and key != "seed":
        return None
    try:
        return int(value) if key in ("seed", "bails") else float(value)
    except ValueError:
        kind = "an integer" if key in ("seed", "bails") else "a number"
        raise ValueError(f"{csv_path}, line {number}: {key} must be {kind}, got {value!r}") from None


def _repair(csv_path: str) -> None:
    """Cut a partial last line (from a kill mid-write) so that appends start on a fresh line."""
    if not os.path.exists(csv_path):
        return
    with open(csv_path, "rb+") as fh:
        data = fh.read()
        if data and not data.endswith(b"\n"):
            fh.truncate(data.rfind(b"\n") + 1)


def _append_row(csv_path: str, row: dict[str, Any]) -> None:
    new = not os.path.exists(csv_path) or os.path.getsize(csv_path) == 0
    with open(csv_path, "a", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        if new:
            writer.writeheader()
        writer.writerow({k: ("" if row[k] is None else row[k]) for k in CSV_FIELDS})
        fh.flush()
        os.fsync(fh.fileno())


def summarize(rows: list[dict[str, Any]], spec: CampaignSpec | None = None) -> dict[str, Any]:
    """``summary.json`` content: counts, success rate with its Wilson 95 % interval, per-metric stats."""
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson_ci(k, n) if n else (0.0, 1.0)
    first = [r for r in rows if r["success"] and not r["bails"]]
    bailed = [r for r in rows if r["bails"]]
    converted = sum(bool(r["success"]) for r in bailed)
    summary: dict[str, Any] = {
        "campaign": spec.to_json() if spec else None,
        "episodes": n, "successes": k, "success_rate": k / n if n else None, "ci95": [lo, hi],
        "successes_first_attempt": len(first),
        "success_rate_first_attempt": len(first) / n if n else None,
        # A loaded episode's "bails" is the retry that loaded it (0: the first attempt).
        "bailed_episodes": len(bailed), "loaded_after_bail": converted,
        "bail_conversion": converted / len(bailed) if bailed else None,
        "loaded_by_retry": dict(sorted(Counter(int(r["bails"]) for r in rows if r["success"]).items())),
        "failure_reasons": dict(Counter(r["failure_reason"] for r in rows if not r["success"])),
        "metrics": {m: metric_stats(r[m] for r in rows) for m in _METRICS},
    }
    return summary


@contextlib.contextmanager
def campaign_lock(out: str) -> Iterator[None]:
    """Hold ``out/campaign.lock`` (an exclusive ``fcntl`` lock) for one campaign run.

    :raises ValueError: another process holds it (naming its pid): two runs on one directory would both
        append the missing episodes.
    """
    path = os.path.join(out, "campaign.lock")
    with open(path, "a+", encoding="utf-8") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "unknown"
            raise ValueError(f"{out} is in use by another campaign (pid {holder} holds {path}); wait for it "
                             f"to finish or choose another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        yield


# ---------------------------------------------------------------------------------------------- main
def check_campaign(spec: CampaignSpec, *, workers: int = 1, backend: str = "local", address: str | None = None) -> None:
    """The checks :func:`run_campaign` makes before it writes anything (the spec checked itself when built):
    backend, workers, the agent and its options (``ValueError``), the cluster extra for Ray (``MissingExtra``)."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if address and backend != "ray":
        raise ValueError("--address is for the ray backend")
    if backend == "ray":
        require_extra("cluster", "the ray backend", ["ray"])
    check_agent(spec.agent, spec.agent_options)


def run_campaign(spec: CampaignSpec, out: str, *, workers: int = 1, backend: str = "local",
                 address: str | None = None, resume: bool = False, plots: bool = True,
                 progress: Callable[[int, int, dict[str, Any]], None] | None = None) -> CampaignResult:
    """Run the episodes of ``spec`` not yet in ``out/episodes.csv``; write ``summary.json`` and plots.

    :param workers: processes (local) or actors (Ray) running episodes in parallel.
    :param backend: ``"local"`` (a process pool) or ``"ray"`` (``ray.init()`` locally, or ``address``).
    :param resume: continue a campaign in ``out`` (with the same or a larger ``episodes``: it extends);
        without it an existing ``episodes.csv`` is an error.
    :param progress: called as ``progress(done, total, row)`` after each episode.
    :raises ValueError: bad arguments, a malformed ``episodes.csv`` (:func:`read_rows`), or another
        campaign running in ``out`` (:func:`campaign_lock`).
    """
    check_campaign(spec, workers=workers, backend=backend, address=address)
    os.makedirs(out, exist_ok=True)
    with campaign_lock(out):
        return _run_locked(spec, out, workers=workers, backend=backend, address=address, resume=resume,
                           plots=plots, progress=progress)


def _run_locked(spec: CampaignSpec, out: str, *, workers: int, backend: str, address: str | None, resume: bool,
                plots: bool, progress: Callable[[int, int, dict[str, Any]], None] | None) -> CampaignResult:
    csv_path = os.path.join(out, "episodes.csv")
    spec_path = os.path.join(out, "campaign.json")
    if os.path.exists(csv_path) and not resume:
        raise ValueError(f"{csv_path} exists: pass --resume to continue that campaign, or choose another --out")
    if resume and os.path.exists(spec_path):
        with open(spec_path, encoding="utf-8") as fh:
            saved = json.load(fh)
        saved.setdefault("localization", "kf")  # written before these fields existed
        saved.setdefault("trailer", {})
        # The same campaign may be resumed with more episodes (it extends); anything else is another one.
        mine = json.loads(json.dumps(spec.to_json()))
        if {k: v for k, v in saved.items() if k != "episodes"} != {k: v for k, v in mine.items() if k != "episodes"}:
            raise ValueError(f"{spec_path} describes another campaign ({saved}); resume needs the same arguments")
    rows = read_rows(csv_path)  # a malformed file is refused before anything is written
    atomic_write_json(spec_path, spec.to_json())
    _repair(csv_path)
    done = {r["seed"] for r in rows}
    seeds = [spec.seed + i for i in range(spec.episodes) if spec.seed + i not in done]
    record_dir = os.path.join(out, "records") if spec.record else None
    series_dir = os.path.join(out, "series")
    for d in (record_dir, series_dir):
        if d:
            os.makedirs(d, exist_ok=True)
    if seeds:
        results = (_ray_results(spec, seeds, workers, record_dir, address) if backend == "ray"
                   else _local_results(spec, seeds, workers, record_dir))
        for row, series in results:
            np.savez_compressed(os.path.join(series_dir, f"episode_{row['seed']}.npz"), **series)
            _append_row(csv_path, row)
            rows.append(row)
            if progress:
                progress(len(rows), spec.episodes, row)
    wanted = range(spec.seed, spec.seed + spec.episodes)
    rows = sorted((r for r in read_rows(csv_path) if r["seed"] in wanted), key=lambda r: r["seed"])
    summary = summarize(rows, spec)
    atomic_write_json(os.path.join(out, "summary.json"), summary)
    if plots:
        from .plots import plot_campaign

        plot_campaign(rows, series_dir, out, title=f"{spec.agent} on {spec.scenario!r}",
                      trailer=spec.trailer_params())
    return CampaignResult(summary, rows, out)
