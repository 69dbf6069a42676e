"""The optional parts of ATLS-Gym (the ``[project.optional-dependencies]`` of pyproject.toml), and the one error
a command raises when the part it needs is not installed.

:data:`EXTRA_MODULES` names the modules each extra's features import; ``tests/test_packaging.py`` imports
them on an install of the core plus that extra alone, so an extra that forgets a package fails there.
"""

from __future__ import annotations

import importlib.util
from typing import Sequence

__all__ = ["EXTRA_MODULES", "MissingExtra", "missing_modules", "require_extra"]

EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "rl": ("stable_baselines3", "sb3_contrib", "torch", "yaml", "tqdm", "rich", "torch.utils.tensorboard"),
    "zoo": ("rl_zoo3", "rl_zoo3.train", "rl_zoo3.enjoy"),
    "cluster": ("ray", "ray.tune", "ray.tune.schedulers"),
    "human": ("pygame",),
    "video": ("moviepy", "moviepy.video.io.ImageSequenceClip"),
}
"""Extra -> the modules its features import (``atls train``/``tune`` and trained agents; ``rl_zoo3``;
``atls tune`` and ``--backend ray``; ``render_mode="human"``; Gymnasium's ``RecordVideo``)."""


class MissingExtra(ImportError):
    """A command needs an extra that is not installed. The message names the extra and how to install it;
    the ``atls`` command line prints it as its one-line error."""

    def __init__(self, what: str, extra: str, missing: Sequence[str] = ()) -> None:
        detail = f" (missing: {', '.join(missing)})" if missing else ""
        super().__init__(f'{what} needs the {extra} extra: pip install "atls-gym[{extra}]"{detail}')
        self.extra = extra


def missing_modules(modules: Sequence[str]) -> list[str]:
    """The ``modules`` that cannot be found (without importing them: cheap, so it can run before any work)."""
    missing = []
    for name in modules:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):  # a parent package is missing, or set to None in sys.modules
            found = False
        if not found:
            missing.append(name)
    return missing


def require_extra(extra: str, what: str, modules: Sequence[str] | None = None) -> None:
    """Raise :class:`MissingExtra` if a module of ``extra`` (default: its :data:`EXTRA_MODULES`' top-level
    packages) is not installed; ``what`` names the feature in the message (e.g. ``"atls train"``)."""
    names = modules if modules is not None else sorted({m.split(".")[0] for m in EXTRA_MODULES[extra]})
    missing = missing_modules(names)
    if missing:
        raise MissingExtra(what, extra, missing)
