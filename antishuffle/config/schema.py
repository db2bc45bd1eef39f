"""The one base of every configuration schema (``StrictModel``): closed, strict, frozen."""

from __future__ import annotations

from collections.abc import Iterable

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

# A key path inside a section, as pydantic writes it: ("events", 2, "at_s") is events[2].at_s
KeyPath = tuple[str | int, ...]


class StrictModel(BaseModel):
    """A configuration section.

    Unknown keys are errors (``extra="forbid"``: a typo never passes silently); values are
    not coerced (``strict``: TOML values are typed, so ``true`` or ``"25"`` is not a number,
    while an integer is accepted as a float); a validated section is frozen.  A TOML array
    reaches a tuple field as a list: such a field says ``Field(strict=False)``.

    Checks that involve several keys of a section go in ``cross_key_problems``: each finding
    names the key it is about, and all of them are reported together with every other
    problem of the file (not the first one only).  They run once the section's own keys are
    valid; a rule between a section and a sibling key (a road segment against the run's
    ``duration_s``) is a field validator of the section that calls ``raise_key_problems``
    with what it finds (pydantic hands it the keys declared before it that were valid).

    Every number is finite (``allow_inf_nan=False``): TOML spells ``inf`` and ``nan``, and
    ``gt=0`` lets ``inf`` through -- an infinite torque bound or sigma is never meant.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    def cross_key_problems(self) -> Iterable[tuple[KeyPath, str]]:
        """(key path inside this section, reason) for each rule across keys this section
        breaks; runs once its own keys are valid."""
        return ()

    @model_validator(mode="after")
    def _check_across_keys(self) -> StrictModel:
        raise_key_problems(type(self).__name__, self.cross_key_problems())
        return self


def raise_key_problems(title: str, found: Iterable[tuple[KeyPath, str]]) -> None:
    """Raise the (key path, reason) findings of a validator as one ``ValidationError``;
    nothing when there are none.  Raised inside a validator, its errors join the file's
    others, each at its own key below the validated value."""
    # pydantic's own "value_error", as a ValueError raised in a validator gives: its
    # message is "Value error, <reason>", which the loader reports as the reason
    errors = [{"type": "value_error", "loc": key, "input": None, "ctx": {"error": ValueError(reason)}}
              for key, reason in found]
    if errors:
        raise ValidationError.from_exception_data(title, errors)
