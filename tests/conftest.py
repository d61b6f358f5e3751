"""Fixtures of the cross-service tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from stack import service_stack


@pytest.fixture(scope="module")
def services(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str]]:
    """The two services with their default settings."""
    with service_stack(tmp_path_factory.mktemp("snap"), redis_url) as (case_url, render_url, _):
        yield case_url, render_url
