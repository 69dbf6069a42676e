"""The `atls` console script: subcommands, the demo, clean errors."""

import json
import subprocess
import sys

from atls_gym.cli import build_parser, main


def test_subcommands_are_registered():
    text = build_parser().format_help()
    for name in ("demo", "evaluate", "reproduce"):
        assert name in text


def test_demo_writes_picture_plots_and_results(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--agent", "random", "--scenario", "calm", "--seed", "3", "--out", str(out)]) == 0
    for name in ("episode.png", "results.json", "controls.png", "wind.png", "trajectory_examples.png"):
        assert (out / name).stat().st_size > 0, name
    result = json.loads((out / "results.json").read_text())
    assert result["seed"] == 3 and result["agent"] == "random" and result["success"] is False
    assert main(["demo", "--agent", "random", "--scenario", "calm", "--seed", "3", "--out", str(out)]) == 0  # rerun


def test_bad_input_is_a_clean_error(tmp_path, capsys):
    assert main(["demo", "--agent", "pilot", "--out", str(tmp_path)]) == 2
    assert "unknown agent 'pilot'" in capsys.readouterr().err


def test_console_script_module_runs():
    proc = subprocess.run([sys.executable, "-m", "atls_gym.cli", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "evaluate" in proc.stdout
