"""Helpers every test tier shares (importable as ``helpers``: tests/ is on the path
through tests/conftest.py)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def wait_until(pred: Callable[[], Any], timeout_s: float, what: str | None = None, *, period_s: float = 0.02) -> Any:
    """``pred()``'s first truthy value, polled every ``period_s`` for ``timeout_s``.

    On time-out: with ``what``, the test fails saying what it waited for; without,
    the last (falsy) value is returned for the caller to judge."""
    end = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() >= end:
            if what is not None:
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
            return v
        time.sleep(period_s)
