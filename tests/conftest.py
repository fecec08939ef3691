"""Helpers for the end-to-end tests: real bridge and node processes on a private ROS_DOMAIN_ID each."""
import os
import sys
from pathlib import Path

import pytest
from sim_bridge.launch import claim_domain, local_env, release_domain

# One machine: loopback only, as a single-host sim setup should run (and about four times cheaper per publish).
# Set here so the in-process rclpy peers and every child process agree.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# Each test gets DDS domains of its own, claimed on the machine, so tests that run side by side (in this session or
# another one: a base of 100 + pid % 50 counted up per test let two sessions meet on a domain) never drive each
# other's car. A test's domains are given back when it ends, its processes stopped.
FIRST_DOMAIN = int(os.environ.get("SF_RSSM_TEST_DOMAIN_BASE", "100"))
_claimed = []


@pytest.fixture
def domain_env():
    return next_domain_env()


def next_domain_env():
    domain = claim_domain(FIRST_DOMAIN)
    _claimed.append(domain)
    return local_env(domain)


@pytest.fixture(autouse=True)
def _release_domains():
    yield
    while _claimed:
        release_domain(_claimed.pop())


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
