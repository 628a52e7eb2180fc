"""Shared fixtures: the golden-baseline switch. Builders live in ``tests/support``."""

from __future__ import annotations

import pytest


def pytest_addoption(parser):
    parser.addoption("--generate-ref", action="store_true", default=False,
                     help="rewrite tests/baseline/*.usda from the current code")


@pytest.fixture
def generate_ref(request):
    return request.config.getoption("--generate-ref")
