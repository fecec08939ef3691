"""Helpers for the end-to-end tests: real bridge and node processes on a private ROS_DOMAIN_ID each."""
import itertools
import os
import time

import pytest

from sim_bridge.launch import NODE_BIN, local_env, run_lockstep, start_bridge, start_node  # noqa: F401

# One machine: loopback only, as a single-host sim setup should run (and about four times cheaper per publish).
# Set here so the in-process rclpy peers and every child process agree.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# Each test gets its own DDS domain, so tests that run side by side never drive each other's car.
_domains = itertools.count(int(os.environ.get("SF_RSSM_TEST_DOMAIN_BASE", "100")) + os.getpid() % 50)


@pytest.fixture
def domain_env():
    return local_env(next(_domains))


def next_domain_env():
    return local_env(next(_domains))


def wait_until(predicate, timeout, interval=0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
