"""The one base of every configuration schema (``StrictModel``): closed, strict, frozen."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    """A configuration section.

    Unknown keys are errors (``extra="forbid"``: a typo never passes silently); values are
    not coerced (``strict``: TOML values are typed, so ``true`` or ``"25"`` is not a number,
    while an integer is accepted as a float); a validated section is frozen.  A TOML array
    reaches a tuple field as a list: such a field says ``Field(strict=False)``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
