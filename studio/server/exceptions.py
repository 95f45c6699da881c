"""Errors of the studio server; each maps to one HTTP status and a one-line message."""

from __future__ import annotations


class StudioServerError(Exception):
    """Base class; ``status_code`` is the HTTP status the API answers with."""

    status_code = 400


class ControlHeld(StudioServerError):
    """Another browser holds the control lock; this one may only watch."""

    status_code = 409


class NotControlHolder(StudioServerError):
    """A client tried to release a control lock it does not hold."""

    status_code = 409


class Conflict(StudioServerError):
    """The request does not fit the studio's current state (e.g. already recording)."""

    status_code = 409


class PoseStreamUnavailable(Conflict):
    """The world has no pose-stream source (pose error code ``not_active``)."""


class NotPoseOwner(Conflict):
    """A newer pose connection owns the stream (pose error code ``not_owner``)."""


class Unauthorized(StudioServerError):
    """A request without the access token on a server that requires one."""

    status_code = 401


class ControlThreadStopped(StudioServerError):
    """The control thread is not running (stopped, or it crashed: see ``last_error``)."""

    status_code = 503


class RateLimited(StudioServerError):
    """A client sent requests faster than the server accepts them."""

    status_code = 429


class WeakToken(StudioServerError):
    """An access token (``--token`` or ``$STUDIO_TOKEN``) too short to keep others out."""


class BodyTooLarge(Exception):
    """A request body over the limit (answered 413 by the app's handler)."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"request body over {limit} bytes")
        self.limit = limit
