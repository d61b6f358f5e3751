"""Fixtures shared by every test package: a real Redis server, a real Orthanc PACS and numpy's strict error mode."""

from __future__ import annotations

import os
from collections.abc import Iterator

import numpy as np
import pytest

from stereotax_proto.orthanc_server import OrthancServer
from stereotax_proto.redis_server import RedisServer


@pytest.fixture(scope="session")
def redis_url() -> Iterator[str]:
    """STEREOTAX_REDIS_URL when given, else a private redis-server started for this test run."""
    given = os.environ.get("STEREOTAX_REDIS_URL")
    if given:
        yield given
        return
    with RedisServer() as server:
        yield server.url


@pytest.fixture(scope="session")
def orthanc() -> Iterator[OrthancServer]:
    """A private Orthanc PACS (DICOMweb plugin, HTTP basic auth, free port of 127.0.0.1) started for this test run.
    Shared by every test: load series with unique identifiers rather than expecting an empty PACS."""
    with OrthancServer() as server:
        yield server


@pytest.fixture(autouse=True)
def _strict_numpy() -> Iterator[None]:
    with np.errstate(all="raise"):
        yield
