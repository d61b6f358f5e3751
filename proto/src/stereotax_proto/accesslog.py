"""The access log without identifying query values: a PACS search's query string (patient id, accession number,
date) names a patient, so uvicorn's access lines for those routes keep the path and drop the query."""

from __future__ import annotations

import logging

IDENTIFYING_PATHS = ("/api/v1/pacs/",)  # routes whose query strings identify a patient


class RedactQueries(logging.Filter):
    """Rewrites uvicorn access records (args: client, method, path with query, HTTP version, status)."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if isinstance(args, tuple) and len(args) >= 3 and isinstance(args[2], str):
            path, _, query = args[2].partition("?")
            if query and path.startswith(IDENTIFYING_PATHS):
                record.args = (*args[:2], f"{path}?<query not logged>", *args[3:])
        return True


def install() -> None:
    """Once per process: every handler of uvicorn's access logger sees redacted records."""
    logger = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, RedactQueries) for f in logger.filters):
        logger.addFilter(RedactQueries())
