"""Shared plumbing of the sensor parameter blocks: validation and flattening into the kernels' record."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any, ClassVar, Iterator

from ..layout import flat_record


class ParamBlock:
    """Mixin for a frozen dataclass of non-negative float parameters.

    ``PREFIX`` names the block in the flat record the compiled kernels and the model functions read:
    field ``fps`` of a block with prefix ``"camera"`` is ``camera_fps`` there. ``POSITIVE`` lists the
    fields that must be > 0, ``AT_MOST_ONE`` those that are probabilities.
    """

    PREFIX: ClassVar[str] = ""
    POSITIVE: ClassVar[tuple[str, ...]] = ()
    AT_MOST_ONE: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ValueError(f"{name}.{f.name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for field_name in self.POSITIVE:
            if getattr(self, field_name) <= 0:
                raise ValueError(f"{name}.{field_name} must be positive, got {getattr(self, field_name)!r}")
        for field_name in self.AT_MOST_ONE:
            if getattr(self, field_name) > 1:
                raise ValueError(f"{name}.{field_name} is a probability and must be <= 1, "
                                 f"got {getattr(self, field_name)!r}")

    def flat_items(self) -> Iterator[tuple[str, float]]:
        """``(prefix_field, value)`` pairs, the names the model functions use."""
        for f in fields(self):  # type: ignore[arg-type]
            yield f"{self.PREFIX}_{f.name}", getattr(self, f.name)

    def as_record(self) -> Any:
        """The flat fields as a one-element numpy record array (what the compiled kernels read)."""
        return flat_record(self.flat_items())
