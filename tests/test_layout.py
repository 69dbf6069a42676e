"""The named layouts (atls_gym.layout): their tables in the README and the env's docstring, their users."""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import numpy as np
import pytest

from atls_gym.layout import (BOAT_DTYPE, N_INFO, N_NOISE, NOISE, OBS, OBS_HIGH, OBS_LOW, REPORT, Layout, flat_record,
                             observation_table)

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_observation_table_of_the_readme_and_the_docstring_is_the_layout():
    from atls_gym.envs.trailer_loading import TrailerLoadingEnv

    table = observation_table()
    assert table in README.read_text()
    assert table in inspect.cleandoc(TrailerLoadingEnv.__doc__)
    indices = [int(i) for line in table.splitlines()[2:] for i in line.split("|")[1].split(",")]
    assert indices == list(range(OBS.size))   # every column once, in order


def test_layout_columns_by_name():
    lay = Layout("demo", [("a", 1), ("b", 3), ("c", 1)])
    assert (lay["a"], lay["b"], lay["c"]) == (0, slice(1, 4), 4)
    assert (lay.at.a, lay.at.b, lay.at.c, lay.size) == (0, 1, 4, 5)
    assert lay.span("a") == slice(0, 1) and list(lay) == ["a", "b", "c"]
    with pytest.raises(KeyError, match="no field 'd' in the demo layout"):
        lay["d"]
    with pytest.raises(ValueError, match="repeats a field name"):
        Layout("demo", [("a", 1), ("a", 2)])
    with pytest.raises(ValueError, match="width >= 1"):
        Layout("demo", [("a", 0)])


def test_layout_sizes_are_what_the_simulator_allocates():
    from atls_gym.params import PREMIER_INTRIGUE
    from atls_gym.sensors import SensorParams
    from atls_gym.simulator import BoatSimulator
    from atls_gym.trailer import TrailerParams

    sim = BoatSimulator(3, PREMIER_INTRIGUE, TrailerParams(), SensorParams())
    assert sim.obs.shape == (3, OBS.size) and sim.report.shape == (3, REPORT.size)
    assert sim.noise.shape[2] == N_NOISE == 22 and sim.boats.dtype == BOAT_DTYPE
    assert OBS_LOW.shape == OBS_HIGH.shape == (OBS.size,) and np.all(OBS_LOW < OBS_HIGH)
    assert N_INFO == REPORT.at.gnss_ins and NOISE["gnss_ins"] == slice(10, 16)


def test_report_columns_named_as_info_reads_them():
    """One boat's report row, by name, is what its info says."""
    import gymnasium as gym

    import atls_gym  # noqa: F401

    env = gym.make("TrailerLoading-v0", scenario="calm")
    env.reset(seed=3)
    _, reward, _, _, info = env.step(np.array([0.5, 0.2], np.float32))
    row = env.unwrapped._sim.report[0]
    assert row[REPORT["reward"]] == reward == info["reward"]
    np.testing.assert_array_equal(row[REPORT["true_state"]], info["true_state"])
    np.testing.assert_array_equal(row[REPORT["estimate_std"]], info["estimate_std"])
    assert row[REPORT["bow_lateral_std"]] == info["bow_lateral_std"]
    assert (row[REPORT["wind_speed"]], row[REPORT["wind_from"]]) == tuple(info["wind"])
    env.close()


def test_flat_record_merges_and_refuses_a_repeated_name():
    rec = flat_record([("a", 1)], {"b": 2.5}, flat_record([("c", 3)]))
    assert rec.dtype.names == ("a", "b", "c") and rec[0]["b"] == 2.5
    with pytest.raises(ValueError, match="'a' appears twice"):
        flat_record([("a", 1)], {"a": 2})


def test_the_nlp_parameters_are_built_and_read_by_name():
    from mpc_agent.nlp import PARAMETERS, PlanInput

    inp = PlanInput(x0=np.arange(6.0), reference=np.arange(6.0) + 10, q=np.ones(6), r=np.array([2.0, 3.0]),
                    lambda_s=4.0, psi_d=math.pi, wind=(5.0, 6.0), rpm_limit=650.0)
    p = inp.parameter_vector()
    assert p.shape == (PARAMETERS.size,)
    np.testing.assert_array_equal(p[PARAMETERS["reference"]], inp.reference)
    assert p[PARAMETERS["psi_d"]] == math.pi and tuple(p[PARAMETERS["wind"]]) == (5.0, 6.0)
    with pytest.raises(ValueError, match="plan input q has 5 values, expected 6"):
        PlanInput(x0=inp.x0, reference=inp.reference, q=np.ones(5), r=inp.r, lambda_s=0.0, psi_d=0.0,
                  wind=(0.0, 0.0), rpm_limit=650.0).parameter_vector()


def test_hardware_and_the_planner_read_the_layout_without_numba():
    import subprocess
    import sys

    code = ("import sys, hardware.drive, mpc_agent.agent, atls_gym.layout; "
            "assert 'numba' not in sys.modules, sorted(m for m in sys.modules if 'numba' in m)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
