"""System identification (paper, section II-C): maneuver logs in, a boat parameter file out.

* :mod:`.maneuvers` simulates the paper's maneuver set (straight runs, steady turns, zigzags; ahead and
  astern) in open water with sensor noise and light wind, and writes logs;
* :mod:`.log_format` reads, writes and validates those logs (CSV; a real boat's logs convert to it);
* :mod:`.checks` checks their units and conventions against their own kinematics before a fit;
* :mod:`.fit` identifies Table I's coefficients (and the helm channels' delay) by least squares and writes a
  boat TOML;
* :mod:`.cli` is ``atls sysid maneuvers`` / ``atls sysid fit``.
"""

from .checks import check_logs
from .fit import FitOptions, FitResult, fit_logs, format_report, write_boat_toml
from .log_format import ManeuverLog, read_log, read_logs, true_wind_from_apparent, write_log
from .maneuvers import (SensorNoise, WindConditions, paper_maneuvers, short_maneuvers, simulate_maneuvers,
                        write_maneuvers)

__all__ = ["check_logs", "FitOptions", "FitResult", "fit_logs", "format_report", "write_boat_toml", "ManeuverLog",
           "read_log", "read_logs", "true_wind_from_apparent", "write_log", "SensorNoise", "WindConditions",
           "paper_maneuvers", "short_maneuvers", "simulate_maneuvers", "write_maneuvers"]
