"""The `atls` console script: subcommands, the demo, and one error path for every bad argument."""

import argparse
import json
import subprocess
import sys

import pytest

from atls_gym.cli import build_parser, main


def test_subcommands_are_registered():
    text = build_parser().format_help()
    for name in ("demo", "evaluate", "reproduce", "sysid", "train", "tune", "mabx-sim", "replay", "drive"):
        assert name in text


def test_demo_writes_picture_plots_and_results(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--agent", "random", "--scenario", "calm", "--seed", "3", "--out", str(out)]) == 0
    for name in ("episode.png", "results.json", "controls.png", "wind.png", "trajectory_examples.png"):
        assert (out / name).stat().st_size > 0, name
    result = json.loads((out / "results.json").read_text())
    assert result["seed"] == 3 and result["agent"] == "random" and result["success"] is False
    assert main(["demo", "--agent", "random", "--scenario", "calm", "--seed", "3", "--out", str(out)]) == 0  # rerun


def test_console_script_module_runs():
    proc = subprocess.run([sys.executable, "-m", "atls_gym.cli", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "evaluate" in proc.stdout


# Every subcommand's bad arguments: (argv, what the one line must say). Paths are relative to an empty work
# directory; IN/ names files made beforehand in another directory.
BAD = [
    (["frobnicate"], "argument COMMAND: invalid choice: 'frobnicate'"),
    (["demo", "--agent", "pilot"], "invalid choice: 'pilot'"),
    (["demo", "--scenario", "windy"], "invalid choice: 'windy'"),
    (["demo", "--seed", "-1"], "'-1' is not an integer >= 0"),
    (["demo", "--out", "IN/file"], "File exists"),
    (["evaluate", "--out", "o"], "the following arguments are required: --agent"),
    (["evaluate", "--agent", "pilot", "--out", "o"], "unknown agent 'pilot'"),
    (["evaluate", "--agent", "random", "--out", "o", "--option", "anemomter=false"],
     "unknown reset option(s) 'anemomter'"),
    (["evaluate", "--agent", "random", "--out", "o", "--option", "wind_speed=-3"], "'wind_speed' must be in [0, 30]"),
    (["evaluate", "--agent", "random", "--out", "o", "--option", "windy"], "must look like key=value"),
    (["evaluate", "--agent", "mpc", "--out", "o", "--agent-option", "nosuch=1"], "unknown MPCConfig field(s): nosuch"),
    (["evaluate", "--agent", "random", "--out", "o", "--trailer-option", "flair=0.3"],
     "unknown trailer option(s) flair"),
    (["evaluate", "--agent", "random", "--out", "o", "--localization", "gps"], "invalid choice: 'gps'"),
    (["evaluate", "--agent", "random", "--out", "o", "--episodes", "0"], "'0' is not a positive integer"),
    (["evaluate", "--agent", "random", "--out", "o", "--workers", "0"], "'0' is not a positive integer"),
    (["evaluate", "--agent", "random", "--out", "o", "--address", "auto"], "--address is for the ray backend"),
    (["evaluate", "--agent", "sac:nomodel", "--out", "o"], "cannot read the model file 'nomodel'"),
    (["train", "--algo", "sac", "--out", "o", "--sensors", "perfect"], "invalid choice: 'perfect'"),
    (["reproduce"], "the following arguments are required: --out"),
    (["reproduce", "--out", "o", "--episodes", "0"], "'0' is not a positive integer"),
    (["reproduce", "--out", "o", "--workers", "x"], "'x' is not a positive integer"),
    (["sysid"], "the following arguments are required: SUBCOMMAND"),
    (["sysid", "maneuvers", "--out", "o", "--set", "long"], "invalid choice: 'long'"),
    (["sysid", "maneuvers", "--out", "o", "--noise-scale", "-1"], "--noise-scale must be a number >= 0"),
    (["sysid", "maneuvers", "--out", "o", "--params", "nofile.toml"], "cannot read boat parameter file"),
    (["sysid", "maneuvers", "--out", "IN/file"], "exists and is not a directory"),
    (["sysid", "fit", "nolog.csv", "--out", "b.toml"], "cannot read log 'nolog.csv'"),
    (["sysid", "fit", "IN/bad.csv", "--out", "b.toml"], "line 3"),
    (["sysid", "fit", "IN/bad.csv", "--out", "b.toml", "--window", "0"], "'0' is not a positive number"),
    (["sysid", "fit", "IN/bad.csv", "--out", "b.toml", "--fix", "m99"], "unknown coefficient 'm99'"),
    (["sysid", "fit", "IN/bad.csv", "--out", "nodir/b.toml"], "does not exist"),
    (["train", "--algo", "a2c", "--out", "o"], "invalid choice: 'a2c'"),
    (["train", "--algo", "sac", "--out", "o", "-params", "learnin_rate:1e-3"],
     "hyper-parameter 'learnin_rate' is not an argument of SAC (did you mean 'learning_rate'?)"),
    (["train", "--algo", "ppo", "--out", "o", "-params", "policy_kwargs:dict(net_arc=[64])"],
     "policy_kwargs key 'net_arc' is not an argument of PPO's ActorCriticPolicy (did you mean 'net_arch'?)"),
    (["train", "--algo", "sac", "--out", "o", "-params", "seed:1"], "'seed' is set by atls train (--seed)"),
    (["train", "--algo", "sac", "--out", "o", "-params", "nocolon"], "must look like key:value"),
    (["train", "--algo", "sac", "--out", "o", "-params", "env_kwargs:{'scenaro': 'calm'}"],
     "env_kwargs key 'scenaro' is not an argument of TrailerLoading-v0"),
    (["train", "--algo", "sac", "--out", "o", "--config", "nofile.yml"], "cannot read nofile.yml"),
    (["train", "--algo", "sac", "--out", "o", "--timesteps", "0"], "'0' is not a positive integer"),
    (["train", "--algo", "sac", "--out", "o", "--scenario", "windy"], "invalid choice: 'windy'"),
    (["train", "--algo", "sac", "--out", "o", "--bc-demos", "no.npz"], "demonstrations file 'no.npz' does not exist"),
    (["train", "--algo", "sac", "--out", "o", "--action-repeat", "0"], "'0' is not a positive integer"),
    (["train", "--algo", "sac", "--out", "o", "--threads", "0"], "'0' is not a positive integer"),
    (["tune", "--algo", "ppo", "--out", "o", "--timesteps", "100"],
     "--timesteps 100 is below one update of PPO: its first gradient step comes after 32768 timesteps "
     "(n_steps 256 x n_envs 128)"),
    (["tune", "--algo", "sac", "--out", "o", "--timesteps", "1000"], "first gradient step comes after 5001 timesteps"),
    (["tune", "--algo", "sac", "--out", "o", "--samples", "0"], "'0' is not a positive integer"),
    (["tune", "--algo", "sac", "--out", "o", "--space", "nofile.yml"], "cannot read nofile.yml"),
    (["tune", "--algo", "sac", "--out", "o", "--metric", "loss"], "invalid choice: 'loss'"),
    (["tune", "--algo", "sac", "--out", "o", "-params", "learnin_rate:1"], "'learnin_rate' is not an argument"),
    (["tune", "--algo", "sac", "--out", "o", "--cpus-per-trial", "0"], "'0' is not a positive number"),
    (["mabx-sim", "--log", "nodir/x.jsonl"], "--log 'nodir/x.jsonl': its directory"),
    (["mabx-sim", "--command-timeout-ms", "0"], "'0' is not a positive number"),
    (["mabx-sim", "--calibration", "nofile.toml"], "cannot read calibration file 'nofile.toml'"),
    (["replay", "nofile.jsonl", "--dry-run"], "cannot read episode file 'nofile.jsonl'"),
    (["replay", "IN/garbage.jsonl", "--dry-run"], "garbage.jsonl:1: not valid JSON"),
    (["replay", "IN/garbage.jsonl", "--baud", "0"], "'0' is not a positive integer"),
    (["drive", "--agent", "mpc"], "the following arguments are required: --port"),
    (["drive", "--agent", "mpc", "--port", "p"], "live drive needs --gnss, --wind, --site (or use --sim)"),
    (["drive", "--agent", "mpc", "--port", "p", "--sim", "--options", "{bad"], "--options is not valid JSON"),
    (["drive", "--agent", "mpc", "--port", "p", "--sim", "--options", '{"wnd": 1}'], "unknown reset option(s) 'wnd'"),
    (["drive", "--agent", "pilot", "--port", "p", "--sim"], "agent: expected mpc or 'module:attr'"),
    (["drive", "--agent", "sac:nomodel", "--port", "p", "--sim"], "cannot read the model file 'nomodel'"),
    (["drive", "--agent", "nomod:attr", "--port", "p", "--sim"], "cannot import agent module 'nomod'"),
    (["drive", "--agent", "mpc", "--port", "p", "--sim", "--estimator", "nomod:X"],
     "cannot import estimator module 'nomod'"),
    (["drive", "--agent", "mpc", "--port", "p", "--sim", "--max-steps", "0"], "'0' is not a positive integer"),
    (["drive", "--agent", "mpc", "--port", "p", "--sim", "--scenario", "windy"], "invalid choice: 'windy'"),
    (["drive", "--agent", "mpc", "--port", "p", "--sim", "--log", "nodir/run.mcap"], "--log 'nodir/run.mcap'"),
]


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty work directory (the cwd) and the input files the bad commands name as IN/..."""
    inputs = tmp_path / "in"
    inputs.mkdir()
    (inputs / "file").write_text("not a directory\n")
    (inputs / "garbage.jsonl").write_text("garbage\n")
    (inputs / "bad.csv").write_text("t_s,x_m,y_m,psi_rad,u_mps,v_mps,r_radps,n_rpm,alpha_rad\n"
                                    "0.0,0,0,0,1,0,0,800,0\n0.1,0,0,0,nan,0,0,800,0\n")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return work, inputs


def _command(argv):
    words = []
    for word in argv:
        if word.startswith("-") or (words and words[0] != "sysid") or len(words) == 2:
            break
        words.append(word)
    return "atls" if argv[0] == "frobnicate" else "atls " + " ".join(words)


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_every_bad_argument_is_one_line_exit_2_and_no_files(workdir, capsys, argv, message):
    work, inputs = workdir
    before = sorted(p.name for p in inputs.iterdir())
    argv = [a.replace("IN/", f"{inputs}/") for a in argv]
    assert main(argv) == 2
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert len(lines) == 1, out.err
    assert lines[0].startswith(f"{_command(argv)}: error: "), lines[0]
    assert message in lines[0]
    assert list(work.iterdir()) == [] and sorted(p.name for p in inputs.iterdir()) == before


def test_hyper_parameter_sb3_refuses_at_build_leaves_no_out(workdir, capsys):
    work, _ = workdir
    assert main(["train", "--algo", "sac", "--out", "o", "--scenario", "calm", "--no-progress-bar", "--verbose", "0",
                 "-params", "buffer_size:'big'"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("atls train: error: SAC refuses these hyper-parameters")
    assert list(work.iterdir()) == []


def test_python_m_hardware_has_the_same_error_path(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hardware", "replay", str(tmp_path / "no.jsonl"), "--dry-run"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert proc.stderr.startswith("atls replay: error: cannot read episode file")


def _hide(monkeypatch, *modules):
    """Make ``modules`` unimportable, as on an install without their extra, and forget what imported them."""
    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)
    for name in [m for m in sys.modules if m == "rl_agents" or m.startswith("rl_agents.")]:
        monkeypatch.delitem(sys.modules, name)


def test_subcommands_needing_the_rl_extra_stay_listed_and_name_it(workdir, capsys, monkeypatch):
    work, _ = workdir
    _hide(monkeypatch, "torch", "stable_baselines3", "sb3_contrib", "yaml")
    text = " ".join(build_parser().format_help().split())
    assert "train train an RL agent" in text and "[needs the rl extra]" in text
    assert "tune hyper-parameter sweep on Ray Tune [needs the rl and cluster extras]" in text
    for argv in (["train", "--algo", "sac", "--out", "o"], ["tune", "--algo", "sac", "--out", "o"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"atls {argv[0]}: error: atls {argv[0]} needs the rl extra: "
                                                   'pip install "atls-gym[rl]" (missing: ')
    assert list(work.iterdir()) == []


def test_tune_without_ray_names_the_cluster_extra(workdir, capsys, monkeypatch):
    work, _ = workdir
    _hide(monkeypatch, "ray")
    assert main(["tune", "--algo", "sac", "--out", "o"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['atls tune: error: atls tune needs the cluster extra: pip install "atls-gym[cluster]" '
                   "(missing: ray)"]
    assert main(["evaluate", "--agent", "random", "--out", "o", "--backend", "ray"]) == 2
    assert "the ray backend needs the cluster extra" in capsys.readouterr().err
    assert list(work.iterdir()) == []


def _parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_help_shows_every_default():
    seen = 0
    for parser in _parsers(build_parser()):
        text = " ".join(parser.format_help().split())
        for action in parser._actions:
            default = action.default
            if not action.option_strings or default in (None, argparse.SUPPRESS) or default is False or default == []:
                continue
            seen += 1
            help_text = " ".join((action.help or "").split())
            assert help_text, f"{parser.prog} {action.option_strings[0]} has no help"
            assert f"(default: {default})" in text or "default" in help_text, (parser.prog, action.option_strings)
    assert seen > 40
