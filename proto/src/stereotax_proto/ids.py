"""The formats of the ids in URLs, checked before an id is used (looked up, forwarded, audited, logged)."""

from __future__ import annotations

from typing import Annotated
from urllib.parse import quote

from fastapi import Path

RECORD_ID = r"^[0-9a-f]{16}$"  # cases, volumes, recordings: secrets.token_hex(8)
SESSION_ID = r"^s_[A-Za-z0-9]{16}$"  # streaming sessions

CaseId = Annotated[str, Path(pattern=RECORD_ID, description="a case id (16 hex digits)")]
VolumeId = Annotated[str, Path(pattern=RECORD_ID, description="a volume id (16 hex digits)")]
IeegId = Annotated[str, Path(pattern=RECORD_ID, description="an iEEG recording id (16 hex digits)")]
ContactsId = Annotated[str, Path(pattern=RECORD_ID, description="a contact set id (16 hex digits)")]
SessionId = Annotated[str, Path(pattern=SESSION_ID, description="a session id (s_ and 16 letters or digits)")]


def case_path(*segments: str) -> str:
    """``/api/v1/cases/<segment>/…`` with every segment quoted: an id can never add a query, a fragment or a level."""
    return "/api/v1/cases/" + "/".join(quote(s, safe="") for s in segments)
