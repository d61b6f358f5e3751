"""De-identification (DICOM PS3.15 Annex E, Basic Application Level Confidentiality Profile): a volume keeps only
its voxels, its geometry, its modality and how its pixels were encoded. Everything else of the headers is dropped;
the series' UID survives only as a salted hash, to refuse a second import of one series."""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from pathlib import Path

DROPPED = (
    "patient identity (name, ID, other IDs, birth date, sex, age, size, weight, address, ethnic group)",
    "names of physicians, operators and other persons",
    "institution, department and station names and addresses",
    "accession number, study ID, requested procedure and scheduled step",
    "dates and times (study, series, acquisition, content)",
    "device serial numbers, software versions, protocol names",
    "free-text descriptions and comments (study, series, image, patient)",
    "private tags",
    "UIDs (study, series, instance, frame of reference; the series' kept only as a salted hash)",
    "file names and folder structure of the upload",
)
SALT_FILE = "uid-salt"


def salt(data_dir: Path, configured: str | None) -> bytes:
    """STEREOTAX_UID_SALT, else a random salt made once and kept (mode 0600) in the data directory."""
    if configured:
        return configured.encode()
    path = data_dir / SALT_FILE
    try:
        return path.read_bytes()
    except FileNotFoundError:
        pass
    value = secrets.token_hex(32).encode()
    tmp = data_dir / f".{SALT_FILE}.{secrets.token_hex(4)}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(value)
    try:
        os.link(tmp, path)  # the first import to get here wins; the others read its salt
    except FileExistsError:
        pass
    finally:
        tmp.unlink()
    return path.read_bytes()


def series_key(key: bytes, identity: str) -> str:
    return hmac.new(key, identity.encode(), hashlib.sha256).hexdigest()[:32]
