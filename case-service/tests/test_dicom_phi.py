"""De-identification (DICOM PS3.15 Annex E, Basic Application Level Confidentiality Profile): identifying strings
planted in every text element kind of a series (PN, LO, SH, DA, TM, DT, UI, AE, ST, LT, private blocks, nested
sequences) are found nowhere after import — not in the data directory, not in Redis, not in any API answer of the
case, not in the logs."""

from __future__ import annotations

import gzip
import json
import logging
from collections.abc import Iterable
from typing import Any

import pytest
import redis
from dicom_helpers import imported, parts
from dicomgen import SeriesSpec, plant_phi, series_datasets
from fastapi.testclient import TestClient

from case_service.settings import Settings

PREFIX = "QZXJ7"  # leads every planted text marker; itself a marker (a value cut short still shows)
Found = list[tuple[str, str]]  # (where, marker)


def leaks(where: str, haystack: bytes, markers: Iterable[str]) -> Found:
    """The markers in ``haystack``, case-insensitively, encoded as UTF-8 (= latin-1 for these ASCII markers) or
    UTF-16-LE."""
    low = haystack.lower()
    return [(where, m) for m in markers if m.lower().encode() in low or m.lower().encode("utf-16-le") in low]


def _unpacked(data: bytes) -> bytes:
    return gzip.decompress(data) if data[:2] == b"\x1f\x8b" else data


def data_dir_contents(settings: Settings) -> list[tuple[str, bytes]]:
    """Every file under the data directory (gzip ones inflated), with its path."""
    files = [p for p in settings.data_dir.rglob("*") if p.is_file()]
    assert any(p.name == "record.json" for p in files), f"no record.json under {settings.data_dir}: scan is empty"
    return [(str(p), _unpacked(p.read_bytes())) for p in files]


def _redis_value(r: redis.Redis, key: bytes, kind: str) -> Any:
    if kind == "string":
        return r.get(key)
    if kind == "hash":
        return r.hgetall(key)
    if kind == "list":
        return r.lrange(key, 0, -1)
    if kind == "set":
        return r.smembers(key)
    if kind == "zset":
        return r.zrange(key, 0, -1, withscores=True)
    if kind == "stream":
        return r.xrange(key)
    return f"<{kind}>"


def redis_contents(settings: Settings) -> list[tuple[str, bytes]]:
    """Every key with the test's prefix and its value, whatever the type (string, hash, list, set, zset, stream)."""
    r = redis.Redis.from_url(settings.redis_url)
    out: list[tuple[str, bytes]] = []
    for key in r.scan_iter(match=f"{settings.key_prefix}*", count=1000):
        raw_kind = r.type(key)
        kind = raw_kind.decode() if isinstance(raw_kind, bytes) else str(raw_kind)
        value = _redis_value(r, key, kind)
        out.append((f"redis {key!r} ({kind})", key + repr(value).encode()))
    r.close()
    assert out, f"no Redis key starts with {settings.key_prefix}: scan is empty"
    return out


def api_contents(client: TestClient, case_id: str, record: dict[str, Any]) -> list[tuple[str, bytes]]:
    """Every GET answer about the case: case, case list, volume list, record, manifest, every level and brick
    array, the NIfTI download (inflated) and the audit log."""
    urls = [
        f"/api/v1/cases/{case_id}",
        "/api/v1/cases",
        f"/api/v1/cases/{case_id}/volumes",
        f"/api/v1/cases/{case_id}/volumes/{record['id']}",
        record["data_url"],
        record["nifti_url"],
        f"/api/v1/audit?case_id={case_id}",
        "/api/v1/audit",
    ]
    manifest = client.get(record["data_url"]).json()
    for level in manifest["levels"]:
        urls.append(level["url"])
        if "bricks" in level:
            urls += [level["bricks"]["min_url"], level["bricks"]["max_url"]]
    out = []
    for url in urls:
        r = client.get(url)
        assert r.status_code == 200, f"GET {url}: {r.status_code} {r.text[:300]}"
        out.append((f"GET {url}", _unpacked(r.content)))
    return out


def log_contents(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str], recwarn: Any
) -> list[tuple[str, bytes]]:
    """Log records (message, arguments, exception text), stdout/stderr and warnings raised during the test."""
    records = [
        f"{rec.name} {rec.getMessage()} {rec.args!r} {rec.exc_text or ''} {getattr(rec, '__dict__', '')!r}"
        for rec in caplog.records
    ]
    captured = capsys.readouterr()
    warned = [f"{w.category.__name__}: {w.message}" for w in recwarn.list]
    return [
        ("logs", "\n".join(records).encode()),
        ("stdout/stderr", (captured.out + captured.err).encode()),
        ("warnings", "\n".join(warned).encode()),
    ]


def test_planted_identifying_data_is_stored_nowhere(
    client: TestClient,
    case_id: str,
    settings: Settings,
    caplog: pytest.LogCaptureFixture,
    capsys: pytest.CaptureFixture[str],
    recwarn: Any,
) -> None:
    """A 3-slice CT with markers planted in every identifying element (and the UIDs): imported as one volume whose
    ``deidentification.dropped`` is non-empty and marker-free; then no marker (case-insensitive, UTF-8 / latin-1 /
    UTF-16) in any file of the data directory, any Redis key or value of the test's prefix, any API answer of the
    case, the logs at DEBUG for every logger, stdout/stderr or warnings."""
    for name in [None, *logging.root.manager.loggerDict]:
        caplog.set_level(logging.DEBUG, logger=name)
    datasets = series_datasets(SeriesSpec(shape=(10, 8, 3)))
    markers = {PREFIX}
    for ds in datasets:
        markers |= set(plant_phi(ds, PREFIX))
    files = parts(datasets)
    in_upload = {m for _, m in leaks("upload", b"".join(data for _, data in files), markers)}
    assert in_upload == markers, f"the scanner misses planted markers: {sorted(markers - in_upload)}"

    response = imported(client, case_id, files)
    assert len(response["volumes"]) == 1, response
    record = response["volumes"][0]
    dropped = record["deidentification"]["dropped"]
    assert dropped and all(isinstance(d, str) and d for d in dropped), f"nothing listed as dropped: {dropped}"
    assert not leaks("deidentification.dropped", repr(dropped).encode(), markers)

    scanned = [("import answer", json.dumps(response).encode())]
    scanned += api_contents(client, case_id, record) + data_dir_contents(settings) + redis_contents(settings)
    scanned += log_contents(caplog, capsys, recwarn)
    found = [hit for where, data in scanned for hit in leaks(where, data, markers)]
    assert not found, f"{len(found)} planted identifying strings kept, e.g.: " + "; ".join(
        f"{m!r} in {w}" for w, m in found[:15]
    )
