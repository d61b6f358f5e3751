"""Case-service fixtures: settings with a private key prefix and data dir, and an HTTP client."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from case_service.app import create_app
from case_service.settings import Settings

ADMIN = "test-admin-token-0123456789"


@pytest.fixture
def settings(tmp_path: Path, redis_url: str) -> Settings:
    return Settings(
        redis_url=redis_url,
        data_dir=tmp_path / "data",
        admin_token=ADMIN,
        key_prefix=f"test-{uuid.uuid4().hex[:8]}",
        fsync=False,
    )


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {ADMIN}"}) as c:
        yield c


@pytest.fixture
def case_id(client: TestClient) -> str:
    r = client.post("/api/v1/cases", json={"label": "test case"})
    assert r.status_code == 201, r.text
    return str(r.json()["id"])
