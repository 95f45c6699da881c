"""Errors of the job runner; each message is one line a user can act on."""

from __future__ import annotations


class JobError(Exception):
    """Base class for job errors."""


class JobParamsError(JobError, ValueError):
    """A job's parameters cannot make a command: a path leaving the data folder, a missing
    checkpoint, a bad episode id. ``field`` names the parameter (the API answers 422 with it)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


class UnknownJob(JobError, KeyError):
    """No job with that id in the data folder."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class JobStateError(JobError):
    """The job is not in a state that allows it (cancel a finished job, resume a running one)."""


class JobStoreError(JobError):
    """The jobs table cannot be used (written by a newer studio, or the file is unreadable)."""
