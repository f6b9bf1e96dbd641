"""Module-scoped Hopper fixtures shared by the update tests (engine update, reference path)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.helpers import hopper_envs, random_replay


@pytest.fixture(scope="module")
def envs() -> Any:
    """A Hopper-v4 ``EnvBundle`` (seed 0, one test env), torch on one thread."""
    return hopper_envs()


@pytest.fixture(scope="module")
def replay(envs: Any) -> Any:
    """1500 uniform-random Hopper transitions (with episode ends)."""
    return random_replay(envs)
