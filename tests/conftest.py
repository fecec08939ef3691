"""Helpers for the end-to-end tests: real bridge and node processes on a private ROS_DOMAIN_ID each."""
import itertools
import os
import sys
from pathlib import Path

import pytest
from sim_bridge.launch import local_env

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


sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import make_fixture_bags  # noqa: E402

FIXTURE_STEPS = 200


@pytest.fixture(scope="session")
def fixture_run(tmp_path_factory):
    """One seeded recording from the real bridge and node, shared by the bag and training tests."""
    out = tmp_path_factory.mktemp("fixture")
    env = next_domain_env()
    run = make_fixture_bags.make(out, steps=FIXTURE_STEPS, episode_steps=80, seed=4, domain=int(env["ROS_DOMAIN_ID"]))
    return out, run
