"""studio/core: one clock, one pydantic-error line (what every boundary answers a bad value with)."""

from __future__ import annotations

from datetime import timedelta, timezone

import pytest
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from studio.core.clock import utc_now
from studio.core.validation import errors_line, validation_error_line


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    mode: str = Field(pattern="^(soft|hard)$")
    steps: int = Field(default=1, ge=1)

    @field_validator("steps")
    @classmethod
    def _even(cls, value: int) -> int:
        if value % 2:
            raise ValueError(f"steps must be even, got {value}")
        return value


def _line(data) -> str:
    with pytest.raises(ValidationError) as info:
        _Body.model_validate(data)
    return validation_error_line(info.value)


def test_utc_now_is_timezone_aware_utc():
    now = utc_now()
    assert now.tzinfo is not None and now.utcoffset() == timedelta(0)
    assert abs(now - now.astimezone(timezone.utc)) == timedelta(0)


def test_each_kind_of_error_reads_as_one_line_with_where_and_what():
    assert _line({}) == "missing field 'mode'"
    assert _line({"mode": "soft", "x": 1}) == "unexpected field 'x'"
    # a validator's own text is shown as it wrote it, after the field it is about
    assert _line({"mode": "soft", "steps": 3}) == "steps: steps must be even, got 3"
    # pydantic's own message gets the value that came
    firm = _line({"mode": "firm"})
    assert firm.startswith("mode: String should match pattern") and firm.endswith(', got "firm"')
    assert "\n" not in firm


def test_more_problems_are_counted_not_listed():
    assert _line({"steps": 0, "x": 1}).endswith("(and 2 more problems)")
    assert _line({"mode": 1, "x": 1}).endswith("(and 1 more problem)")


def test_malformed_json_and_the_frameworks_body_location():
    with pytest.raises(ValidationError) as info:
        _Body.model_validate_json('{"mode": ')
    assert validation_error_line(info.value).startswith("malformed JSON: ")
    # FastAPI reports request bodies under "body": the field path leaves it out
    assert errors_line([{"type": "missing", "loc": ("body", "mode"), "msg": "Field required"}]) == "missing field 'mode'"


def test_long_inputs_are_cut():
    line = _line({"mode": "x" * 500})
    assert len(line) < 200 and line.endswith("...")
