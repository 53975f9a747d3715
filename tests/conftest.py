"""Test tiers follow the folder a test lives in (tests/unit, tests/sim, ...).

Markers are strict (pyproject), so a tier is one folder name away and no test has
to remember to mark itself.
"""

from __future__ import annotations

import pathlib

import pytest

_TIERS = ("unit", "sim", "integration", "browser")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        parts = pathlib.Path(str(item.fspath)).parts
        for tier in _TIERS:
            if tier in parts:
                item.add_marker(getattr(pytest.mark, tier))
                break
