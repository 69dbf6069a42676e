"""rl-zoo3 hyper-parameter files for ``TrailerLoading-v0`` (``ALGO.yml``), also importable as modules.

rl-zoo3 takes ``--conf-file`` as a YAML path or as a Python module with a ``hyperparams`` dict, so an
installed ATLS-Gym needs no path: ``python -m rl_zoo3.train --algo sac --env TrailerLoading-v0
--gym-packages atls_gym --conf-file rl_agents.hyperparams.sac``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

__all__ = ["load"]


def load(algo: str) -> dict[str, Any]:
    """The whole ``ALGO.yml`` (env id -> hyper-parameters)."""
    with open(Path(__file__).with_name(f"{algo}.yml"), encoding="utf-8") as fh:
        return yaml.safe_load(fh)
