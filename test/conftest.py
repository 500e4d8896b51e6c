"""Test isolation for the ROS tests: DDS on loopback only, one ROS_DOMAIN_ID per test."""
import itertools
import os
import time

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)

# domains 1..100, offset by the process id so that concurrent runs rarely meet
_DOMAINS = itertools.count((os.getpid() * 7) % 50)


@pytest.fixture
def domain_id(monkeypatch) -> int:
    """A ROS_DOMAIN_ID of this test's own (also exported for child processes)."""
    d = 1 + next(_DOMAINS) % 100
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    return d


def spin_until(executor, predicate, timeout: float = 60.0, what: str = "condition") -> None:
    """Spin ``executor`` until ``predicate()`` holds; fail after ``timeout`` wall seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        executor.spin_once(timeout_sec=0.05)
