"""Storage quotas: what an import writes is counted per case and per importing token, refused (413 quota_exceeded)
before it becomes visible, reserved atomically in Redis, and given back when records or cases are deleted."""

from __future__ import annotations

import asyncio
import gzip
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient
from ieeggen import basic, post
from nifti_helpers import imported, upload
from niftigen import make, pattern, to_bytes
from redis.asyncio import Redis

from case_service.catalogue import Catalogue, new_id
from case_service.settings import Settings

MIB = 1024**2


def du(path: Path) -> int:
    """Bytes of every file under ``path`` (what the quota counts)."""
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def storage(client: TestClient, case_id: str) -> dict[str, Any]:
    r = client.get(f"/api/v1/cases/{case_id}")
    assert r.status_code == 200, r.text
    value: dict[str, Any] = r.json()["storage"]
    return value


def refusal(r: Any) -> dict[str, Any]:
    assert r.status_code == 413, r.text
    detail: dict[str, Any] = r.json()["detail"]
    assert detail["code"] == "quota_exceeded", detail
    return detail


def nothing_left(settings: Settings, case_id: str) -> None:
    assert list((settings.data_dir / "tmp").iterdir()) == [], "the staged import was removed"
    folder = settings.data_dir / "cases" / case_id
    assert not folder.exists() or du(folder) == 0, "nothing of the refused import is visible"


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def send(client: TestClient, case_id: str, content: bytes, headers: dict[str, str] | None = None) -> Any:
    """POST a volume as the given token (the admin when none)."""
    files = {"file": ("x.nii", content)}
    return client.post(f"/api/v1/cases/{case_id}/volumes", files=files, data={"modality": "MR"}, headers=headers)


def stored(client: TestClient, case_id: str, content: bytes, headers: dict[str, str] | None = None) -> Any:
    r = send(client, case_id, content, headers)
    assert r.status_code == 201, r.text
    return r.json()


VOLUME = to_bytes(make(pattern((64, 64, 64))))  # int16: 512 KiB of voxels, about 600 kB stored with its pyramid


def test_zeros_bomb_is_refused_from_its_header(client: TestClient, case_id: str, settings: Settings) -> None:
    """The finding: 130 kB of gzip (512³ zeros) would write about 150 MB; with a 64 MiB case quota it is refused
    from the header's dimensions, before the voxels are decompressed, and nothing is written."""
    bomb = gzip.compress(to_bytes(make(np.zeros((512, 512, 512), np.uint8))), compresslevel=9)
    assert len(bomb) < 200_000
    settings.case_quota_bytes = 64 * MIB
    started = time.perf_counter()
    detail = refusal(upload(client, case_id, bomb, "zeros.nii.gz"))
    elapsed = time.perf_counter() - started
    assert "STEREOTAX_CASE_QUOTA_BYTES" in detail["message"]
    assert "512×512×512 uint8" in detail["message"], "refused from what the header declares"
    assert "64 MiB" in detail["message"] and "128 MiB" in detail["message"]
    assert detail["quota_bytes"] == 64 * MIB and detail["import_bytes"] >= 512**3 and detail["used_bytes"] == 0
    assert detail["setting"] == "STEREOTAX_CASE_QUOTA_BYTES"
    nothing_left(settings, case_id)
    assert storage(client, case_id) == {"used_bytes": 0, "importing_bytes": 0, "quota_bytes": 64 * MIB}
    print(f"512³ zeros ({len(bomb) / 1000:.0f} kB gzip) refused in {elapsed * 1000:.0f} ms")


def test_the_exact_size_is_checked_before_the_record_is_visible(
    client: TestClient, case_id: str, settings: Settings
) -> None:
    """The header fits, the pyramid and bricks do not: refused after the import ran, before the commit."""
    settings.case_quota_bytes = 64**3 * 2 + 4096  # the voxels fit, their pyramid levels and bricks do not
    detail = refusal(upload(client, case_id, VOLUME))
    size = detail["import_bytes"]
    assert 64**3 * 2 < size < 64**3 * 2 * 1.3
    assert f"adds {size:,} bytes" in detail["message"]
    nothing_left(settings, case_id)
    assert client.get(f"/api/v1/cases/{case_id}").json()["volumes"] == []
    settings.case_quota_bytes = quota = size + 100  # record.json (ids, times) may differ by a few bytes
    vol = imported(client, case_id, VOLUME)
    on_disk = du(settings.data_dir / "cases" / case_id / "volumes" / vol["id"])
    assert abs(on_disk - size) < 100
    assert storage(client, case_id) == {"used_bytes": on_disk, "importing_bytes": 0, "quota_bytes": quota}
    assert refusal(upload(client, case_id, to_bytes(make(pattern((2, 2, 2))))))["used_bytes"] == on_disk


def test_case_record_reports_usage_of_volumes_and_ieeg(
    client: TestClient, case_id: str, settings: Settings, tmp_path: Path
) -> None:
    assert storage(client, case_id) == {"used_bytes": 0, "importing_bytes": 0, "quota_bytes": settings.case_quota_bytes}
    affine = np.diag([1.5, 1.5, 1.5, 1.0])
    affine[:3, 3] = [-75.0, -90.0, -75.0]
    t1 = imported(client, case_id, to_bytes(make(np.full((101, 121, 101), 80, np.uint8), affine), gz=True))
    r = post(client, case_id, basic(2).write(tmp_path), space_volume_id=t1["id"])
    assert r.status_code == 201, r.text
    on_disk = du(settings.data_dir / "cases" / case_id)
    assert storage(client, case_id)["used_bytes"] == on_disk
    ieeg_bytes = du(settings.data_dir / "cases" / case_id / "ieeg" / r.json()["id"])
    assert ieeg_bytes > 0
    assert client.delete(f"/api/v1/cases/{case_id}/ieeg/{r.json()['id']}").status_code == 204
    assert storage(client, case_id)["used_bytes"] == on_disk - ieeg_bytes
    settings.case_quota_bytes = 0  # 0: unlimited
    assert storage(client, case_id)["quota_bytes"] is None
    created = client.post("/api/v1/cases", json={"label": "new"}).json()
    assert created["storage"] == {"used_bytes": 0, "importing_bytes": 0, "quota_bytes": None}


def test_token_quota_counts_across_cases_and_deletions_give_back(client: TestClient, settings: Settings) -> None:
    importer = bearer(
        client.post("/api/v1/tokens", json={"name": "pacs", "role": "importer", "cases": []}).json()["token"]
    )
    a, b = (client.post("/api/v1/cases", json={"label": x}, headers=importer).json()["id"] for x in "ab")
    first = stored(client, a, VOLUME, importer)
    size = storage(client, a)["used_bytes"]
    settings.token_quota_bytes = size + size // 2
    detail = refusal(send(client, b, VOLUME, importer))
    assert detail["setting"] == "STEREOTAX_TOKEN_QUOTA_BYTES" and detail["used_bytes"] == size
    assert "STEREOTAX_TOKEN_QUOTA_BYTES" in detail["message"] and "this token" in detail["message"]
    assert storage(client, b)["used_bytes"] == 0
    imported(client, b, VOLUME)  # another token (the admin) has its own quota
    assert client.delete(f"/api/v1/cases/{a}/volumes/{first['id']}").status_code == 204
    second = stored(client, b, VOLUME, importer)  # the deleted volume's bytes were given back
    refusal(send(client, a, VOLUME, importer))
    assert client.delete(f"/api/v1/cases/{b}").status_code == 204  # both of b's volumes, the importer's included
    third = stored(client, a, VOLUME, importer)
    assert second["case_id"] == b
    assert storage(client, a)["used_bytes"] == du(settings.data_dir / "cases" / a / "volumes" / third["id"])


def test_concurrent_imports_cannot_both_slip_under_the_quota(
    client: TestClient, case_id: str, settings: Settings
) -> None:
    """Each fits alone, not both: whichever order the two imports reach Redis in, at most one is stored."""
    single = imported(client, client.post("/api/v1/cases", json={"label": "probe"}).json()["id"], VOLUME)
    size = du(settings.data_dir / "cases" / single["case_id"])
    for quota in (size + size // 2, 2 * 64**3 * 2 + 4096):  # refused from the header / only by the exact sizes
        case = client.post("/api/v1/cases", json={"label": f"quota {quota}"}).json()["id"]
        settings.case_quota_bytes = quota
        barrier, statuses = threading.Barrier(2), []

        def one(case: str = case, barrier: threading.Barrier = barrier, statuses: list[int] = statuses) -> None:
            barrier.wait()
            statuses.append(upload(client, case, VOLUME).status_code)

        threads = [threading.Thread(target=one) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(statuses) in ([201, 413], [413, 413]), statuses
        stored = du(settings.data_dir / "cases" / case) if (settings.data_dir / "cases" / case).exists() else 0
        assert stored <= quota
        assert storage(client, case) == {"used_bytes": stored, "importing_bytes": 0, "quota_bytes": quota}
        assert list((settings.data_dir / "tmp").iterdir()) == []
    settings.case_quota_bytes = size + size // 2
    case = client.post("/api/v1/cases", json={"label": "serial"}).json()["id"]
    assert [upload(client, case, VOLUME).status_code for _ in range(2)] == [201, 413]


def test_reservations_are_atomic(redis_url: str) -> None:
    """25 reservations of 100 bytes at once against a 1000-byte quota: exactly 10 are granted."""

    async def scenario() -> None:
        r = Redis.from_url(redis_url)
        cat = Catalogue(r, f"t{os.getpid()}-{time.time_ns()}")
        case = await cat.create_case("x", "t")
        results = await asyncio.gather(
            *(cat.reserve(case.id, "tok", new_id(), 100, case_quota=1000, token_quota=0) for _ in range(25))
        )
        assert sum(res is None for res in results) == 10
        assert (await cat.storage(case.id)).importing == 1000
        token_results = await asyncio.gather(
            *(cat.reserve(new_id(), "tok2", new_id(), 100, case_quota=0, token_quota=550) for _ in range(10))
        )
        assert sum(res is None for res in token_results) == 5
        await r.aclose()

    asyncio.run(scenario())


def test_a_failed_import_releases_its_reservation(client: TestClient, case_id: str, settings: Settings) -> None:
    settings.case_quota_bytes = 700_000
    truncated = VOLUME[: len(VOLUME) // 2]  # the header declares 512 KiB of voxels (reserved), half are there
    r = upload(client, case_id, truncated)
    assert r.status_code == 422 and r.json()["detail"]["code"] == "truncated", r.text
    assert storage(client, case_id) == {"used_bytes": 0, "importing_bytes": 0, "quota_bytes": 700_000}
    imported(client, case_id, VOLUME)
    assert list((settings.data_dir / "tmp").iterdir()) == []
