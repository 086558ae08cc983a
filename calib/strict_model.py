"""The base of every input model (config, sensors, scenarios, campaign
distributions): unknown keys, strings for numbers, NaN and Inf are refused,
and a parsed model cannot change."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["StrictModel", "Positive", "NonNegative"]

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class StrictModel(BaseModel):
    # strict: "1.5" or true is not a number; ints are still accepted for floats.
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
