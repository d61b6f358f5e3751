"""Prometheus metrics of the case service (labels are bounded: record kind and outcome only)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

IMPORT_BUCKETS = (0.1, 0.25, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600)


class CaseMetrics:
    """One registry per app, so tests can run several apps in one process."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.imports = Counter("stereotax_imports_total", "Imports by record kind and outcome (ok, refused, aborted by the client, failed).", ["kind", "result"], registry=r)  # fmt: skip
        self.import_seconds = Histogram("stereotax_import_seconds", "Time to import one record, staged to committed.", ["kind"], buckets=IMPORT_BUCKETS, registry=r)  # fmt: skip
        self.redis_up = Gauge("stereotax_redis_up", "1 when Redis answered the last scrape's ping, else 0.", registry=r)  # fmt: skip
