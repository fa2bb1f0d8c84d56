"""Shared fixtures. Real services live in tests/fixtures/ as plugins (session-scoped)."""

import os

import pytest

pytest_plugins = [
    "tests.fixtures.s3",
    "tests.fixtures.services",
    "tests.fixtures.mlflow_auth",
]

# Ray changes workers' working directory: tests pass absolute paths only.
REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(autouse=True)
def _single_thread_torch():
    """Two cores are shared by the test process and local services; keep torch on one."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


# Fixtures whose tests start a Ray cluster or a shared server: such tests are `slow`
# (`make test-fast` skips them) whether or not their module says so.
SLOW_FIXTURES = {"ray_local", "ray_head", "mlflow_auth_server"}
RAY_FIXTURES = {"ray_local", "ray_head"}
# `make test` runs on both cores (pytest-xdist, --dist loadgroup). Every test that starts or
# joins a Ray cluster (a Ray fixture, or the `ray` marker where it starts one itself) is in
# this one group, so one worker runs them one after another, as the session's Ray and the
# clusters started by subprocesses would not share 2 cores; the other worker runs the rest.
RAY_GROUP = "ray"


def pytest_collection_modifyitems(config, items):
    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        on_ray = bool(RAY_FIXTURES & fixtures) or item.get_closest_marker("ray") is not None
        if on_ray or SLOW_FIXTURES & fixtures:
            item.add_marker(pytest.mark.slow)
        if on_ray:
            item.add_marker(pytest.mark.ray)  # `pytest -m ray` lists the whole group
            item.add_marker(pytest.mark.xdist_group(RAY_GROUP))
