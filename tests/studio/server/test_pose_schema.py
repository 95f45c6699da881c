"""The served pose-protocol schema tells the truth: what it accepts, the server's parser accepts, and
what it refuses, the parser refuses (messages generated from the schema's own keywords); error
replies carry one of a small fixed set of codes."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterator

import pytest

from studio.server.messages.pose import (
    ERROR_CODES,
    UNIT_NORM_TOLERANCE,
    parse_client_message,
    pose_protocol_json_schema,
)
from studio.server.exceptions import Conflict, ControlHeld, NotPoseOwner, PoseStreamUnavailable
from studio.server.routes.pose_ws import error_code
from studio.teleop.exceptions import PoseMessageError

jsonschema = pytest.importorskip("jsonschema")

UNIT = [1.0, 0.0, 0.0, 0.0]
HALF = [0.5, 0.5, 0.5, 0.5]
BASES = [
    {"t": 12.5, "seq": 7, "segments": {"LeftArm": UNIT, "RightHand": HALF}},
    {"type": "pose", "t": 0, "seq": 0, "segments": {"Spine": UNIT, "mixamorig:LeftForeArm": HALF}},
    {"type": "calibrate"},
    {"type": "calibrate", "pose": "tpose"},
    {"type": "calibrate", "pose": "measured", "bones": {"LeftArm": [0, -1, 0], "LeftForeArm": [0, -0.5, 0.8]}},
    {"type": "calibrate", "segment_map": {"UpperArm_L": "LeftArm", "Chest": "Spine"}},
]
# JSON values of every type, and the edges the schema's keywords draw (integer vs float, bounds)
VALUES = [None, True, False, 0, 1, -1, 210, 210.0, 1.5, -0.0, 1.005, 2**63 - 1, 2**63, 1e300, 10**400, 1e15, 1e16,
          "x", "", "LeftArm",
          "tpose", [], {}, UNIT, [1, 0, 0], [0, -1, 0], HALF, {"LeftArm": UNIT}, {"LeftArm": "RightArm"}]
NAMES = ["Head", "LeftArm", "Spine", "{bad}", "", "9Arm", "UpperArm_L", "x" * 64, "x" * 65, "Bip01 L Hand"]


def variants(message: dict) -> Iterator[dict]:
    """The message with each field dropped, replaced by each of VALUES, an extra field added; and
    inside each object-valued field, each entry dropped, replaced, renamed, and components replaced."""
    yield message
    yield {**message, "extra": 1}
    for key in message:
        yield {k: v for k, v in message.items() if k != key}
        for value in VALUES:
            yield {**message, key: value}
        inner = message[key]
        if isinstance(inner, dict):
            for name in list(inner):
                for value in VALUES:
                    yield {**message, key: {**inner, name: value}}
                yield {**message, key: {n: v for n, v in inner.items() if n != name}}
                for new in NAMES:
                    yield {**message, key: {**{n: v for n, v in inner.items() if n != name}, new: inner[name]}}
                if isinstance(inner[name], list):
                    for i in range(len(inner[name])):
                        for value in VALUES[:17]:
                            changed = copy.deepcopy(inner)
                            changed[name][i] = value
                            yield {**message, key: changed}


def _all_unit(message: dict) -> bool:
    """Every quaternion of a frame has unit norm: the one rule JSON Schema cannot state (it is in
    the schema's description)."""
    segments = message.get("segments")
    if message.get("type", "pose") != "pose" or not isinstance(segments, dict):
        return True
    for q in segments.values():
        if isinstance(q, list) and len(q) == 4 and all(isinstance(v, (int, float)) for v in q):
            if abs(math.sqrt(sum(float(v) ** 2 for v in q)) - 1.0) > UNIT_NORM_TOLERANCE:
                return False
    return True


def _server_accepts(message: dict) -> bool:
    try:
        parse_client_message(json.dumps(message))
    except PoseMessageError as exc:
        assert exc.code in ("invalid", "too_large"), exc.code
        return False
    return True


def test_what_the_schema_accepts_the_server_accepts_and_what_it_refuses_the_server_refuses():
    schema = pose_protocol_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    checked, disagreements = 0, []
    for base in BASES:
        assert validator.is_valid(base) and _server_accepts(base), base
        for message in variants(base):
            schema_ok = validator.is_valid(message)
            if schema_ok and not _all_unit(message):
                assert not _server_accepts(message)  # the documented exception
                continue
            checked += 1
            if schema_ok != _server_accepts(message):
                disagreements.append((schema_ok, message))
    assert not disagreements, (len(disagreements), disagreements[:8])
    assert checked > 800


def test_numbers_python_cannot_hold_are_refused_not_crashed_on():
    for raw in ['{"t": 1' + "0" * 400 + ', "seq": 1, "segments": {"LeftArm": [1, 0, 0, 0]}}',
                '{"t": 1, "seq": 1, "segments": {"LeftArm": [1' + "0" * 400 + ', 0, 0, 0]}}',
                '{"t": 1, "seq": 1' + "0" * 5000 + ', "segments": {"LeftArm": [1, 0, 0, 0]}}',
                '{"type": "calibrate", "pose": "measured", "bones": {"LeftArm": [1' + "0" * 400 + ', 0, 0]}}']:
        with pytest.raises(PoseMessageError) as info:
            parse_client_message(raw)
        assert info.value.code == "invalid"


def test_an_integral_float_seq_is_an_integer_as_the_schema_says():
    assert parse_client_message('{"t": 1, "seq": 210.0, "segments": {"LeftArm": [1, 0, 0, 0]}}').seq == 210
    with pytest.raises(PoseMessageError, match="seq: expected an integer"):
        parse_client_message('{"t": 1, "seq": 210.5, "segments": {"LeftArm": [1, 0, 0, 0]}}')


def test_error_codes_are_a_small_fixed_set():
    assert ERROR_CODES == ("invalid", "unknown_segment", "rate_limited", "not_active", "not_owner",
                           "not_calibrated", "too_large")
    assert pose_protocol_json_schema()["x-error-codes"] == list(ERROR_CODES)
    assert error_code(PoseMessageError("malformed JSON: x")) == "invalid"
    assert error_code(PoseMessageError("too big", code="too_large")) == "too_large"
    assert error_code(NotPoseOwner("a newer pose connection owns the stream")) == "not_owner"
    assert error_code(ControlHeld("Holder holds control")) == "not_owner"
    assert error_code(PoseStreamUnavailable("no pose stream")) == "not_active"
    assert error_code(Conflict("anything else")) == "invalid"
    with pytest.raises(PoseMessageError) as info:
        parse_client_message(b"x" * 20000)
    assert info.value.code == "too_large"
