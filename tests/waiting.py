"""Waiting for something a server thread does, shared by the server and browser tests (imported, not collected).

A loaded CI box runs the control thread and the streams slower than their rates, so the tests wait for an outcome
up to a deadline instead of sleeping a fixed window.
"""

from __future__ import annotations

import time
from typing import Callable, TypeVar

T = TypeVar("T")


def poll(probe: Callable[[], T], done: Callable[[T], bool] = bool, timeout_s: float = 5.0,
         period_s: float = 0.05) -> T:
    """Call `probe` until `done(value)` holds or `timeout_s` passes; return the last value, met or not.

    For waits whose outcome the caller asserts on itself, with its own message.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = probe()
        if done(value) or time.monotonic() >= deadline:
            return value
        time.sleep(period_s)


def wait_until(predicate: Callable[[], T], timeout_s: float = 5.0, period_s: float = 0.05,
               what: str = "condition") -> T:
    """Call `predicate` until it returns something truthy and return that; fail the test after `timeout_s`."""
    value = poll(predicate, timeout_s=timeout_s, period_s=period_s)
    if not value:
        raise AssertionError(f"{what} not met within {timeout_s:.1f} s")
    return value
