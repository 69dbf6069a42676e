"""Evaluation campaigns: agents compared on the same seeded episodes (``atls evaluate``, ``atls reproduce``).

:func:`run_campaign` runs N seeded episodes of one agent on one scenario, locally on a process pool or as
Ray tasks, appending a CSV row per finished episode (so an interrupted campaign loses nothing and can
resume), and writes ``summary.json`` and plots. :mod:`.stats` has the Wilson interval and the
interquartile mean used to report success rates honestly.
"""

from .campaign import CampaignResult, run_campaign
from .stats import iqm, metric_stats, wilson_ci

__all__ = ["run_campaign", "CampaignResult", "wilson_ci", "iqm", "metric_stats"]
