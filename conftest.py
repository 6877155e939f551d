"""Shared pytest setup: --runslow, and a private ROS domain id per test."""
import itertools
import os

import pytest

_domains = itertools.count(1 + (os.getpid() % 50))


def pytest_addoption(parser):
    parser.addoption('--runslow', action='store_true', default=False, help='run tests marked slow')


def pytest_collection_modifyitems(config, items):
    if config.getoption('--runslow'):
        return
    skip = pytest.mark.skip(reason='slow experiment: run with --runslow (make test-all)')
    for item in items:
        if 'slow' in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def domain_id():
    """A ROS domain id of this test's own (1..100), so parallel runs never hear each other."""
    return 1 + (next(_domains) % 100)
