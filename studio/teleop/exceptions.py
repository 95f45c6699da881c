"""Errors raised by the teleoperation sources and what feeds them."""

from __future__ import annotations


class TeleopError(ValueError):
    """Base class for teleoperation errors: an input that a source cannot use."""


class GizmoTargetError(TeleopError):
    """A palm target that cannot be used (unknown side, non-finite numbers, zero quaternion)."""


class PoseMessageError(TeleopError):
    """A pose-stream message that cannot be accepted, or a calibrate before any frame; the text is
    one line saying what was expected and what came.

    Attributes:
        code: One of the protocol's fixed error codes (``invalid``, ``unknown_segment``,
            ``not_calibrated``, ``too_large``, ...), for programs; the text is for people.
    """

    def __init__(self, message: str, code: str = "invalid") -> None:
        super().__init__(message)
        self.code = code


class RetargetError(TeleopError):
    """The robot model does not have the arm structure the retargeting expects."""


class BvhError(TeleopError):
    """A BVH file that cannot be read; the message names the file and what was wrong."""


class SkeletonError(TeleopError):
    """A skeleton whose joints cannot be mapped to pose-stream segments, or a bad explicit map."""
