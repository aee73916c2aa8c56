"""Shared test setup.

- ROS discovery stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, DESIGN.md 7).
- ``ros_domain_id`` gives each test its own ROS_DOMAIN_ID (and exports it for the test, so the
  processes a test starts inherit it). Ids come from a pool: SOFT_ARM_TEST_DOMAIN_IDS ("80-85")
  if set; else, when ROS_DOMAIN_ID is set outside 1..40 (a developer's own range), that one id;
  else 1..40 (what `make test` uses), starting at ROS_DOMAIN_ID (random per `make test` run) or an
  id derived from the PID. That starting id stays the session's default, for processes started
  without a fixture; ``domain_ids()`` gives a module- or session-scoped fixture an id of its own.
- The packages are imported as installed (`make venv`); only when one is not importable is its
  source directory put on sys.path, so a bare checkout still runs the pure-library tests.
"""
from __future__ import annotations

import importlib.util
import itertools
import os
import sys
from pathlib import Path
from typing import Iterator

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

for _package in PACKAGES:
    if importlib.util.find_spec(_package) is None:
        sys.path.insert(0, str(REPO_ROOT / "src" / _package))

DEFAULT_DOMAIN_IDS = range(1, 41)


def _domain_pool() -> list[int]:
    spec = os.environ.get("SOFT_ARM_TEST_DOMAIN_IDS", "").strip()
    if spec:
        low, _, high = spec.partition("-")
        pool = list(range(int(low), int(high or low) + 1))
        if not pool or not all(0 <= i <= 101 for i in pool):
            raise pytest.UsageError(f"SOFT_ARM_TEST_DOMAIN_IDS={spec!r}: expected 'a-b' in 0..101")
        return pool
    current = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if current.isdigit() and int(current) not in DEFAULT_DOMAIN_IDS:
        return [int(current)]
    return list(DEFAULT_DOMAIN_IDS)


_POOL = _domain_pool()
_current = os.environ.get("ROS_DOMAIN_ID", "").strip()
_START = _POOL.index(int(_current)) if _current.isdigit() and int(_current) in _POOL \
    else os.getpid() % len(_POOL)
# Tests that start ROS processes without the fixture still stay off the default domain 0.
os.environ["ROS_DOMAIN_ID"] = str(_POOL[_START])
# the session's default id is for processes started without a fixture: the draws begin after it
_DOMAIN_IDS: Iterator[int] = itertools.islice(itertools.cycle(_POOL), _START + 1, None) \
    if len(_POOL) > 1 else itertools.cycle(_POOL)


@pytest.fixture(scope="session")
def domain_ids():
    """``domain_ids()`` draws a ROS_DOMAIN_ID of its own from the pool, for a module- or
    session-scoped fixture that starts ROS processes (a test takes ``ros_domain_id``). Never the
    session's default id in os.environ, which module fixtures used to share back to back (a node
    of one still exiting could meet the next)."""
    return lambda: next(_DOMAIN_IDS)


@pytest.fixture
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> int:
    """A ROS_DOMAIN_ID for this test alone (exported in os.environ for its duration)."""
    domain_id = next(_DOMAIN_IDS)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain_id


@pytest.fixture
def ros_env(ros_domain_id: int) -> dict[str, str]:
    """Environment for a ROS subprocess of this test: this test's domain, localhost discovery."""
    return dict(os.environ)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


TIERS = {"unit": "no DDS and no child process (tests/unit; `make test-fast`)",
         "ros": "real processes, DDS between them (tests/ros)"}


def pytest_configure(config: pytest.Config) -> None:
    for name, text in TIERS.items():
        config.addinivalue_line("markers", f"{name}: {text}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Each test is marked with its folder's tier (``-m unit`` / ``-m ros``)."""
    for item in items:
        tier = Path(str(item.path)).parent.name
        if tier in TIERS:
            item.add_marker(tier)
