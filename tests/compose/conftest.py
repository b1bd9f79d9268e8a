"""The container tier runs only from `make test-compose` (PINNBOT_COMPOSE_TIER=1): it needs a Docker
engine, builds an image and starts the whole stack, so `make test` leaves it out."""

from __future__ import annotations

import os

import pytest


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "compose: builds the image and runs the stack in containers (make test-compose)"
    )


def pytest_collection_modifyitems(config, items):
    if os.environ.get("PINNBOT_COMPOSE_TIER") == "1":
        return
    skip = pytest.mark.skip(reason="the container tier: `make test-compose`")
    for item in items:
        if item.get_closest_marker("compose"):
            item.add_marker(skip)
