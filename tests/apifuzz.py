"""Schemathesis against a running service, from its own ``/openapi.json``: what the CI test and the long run in
``bench/api_fuzz.py`` share. A testing module, not a test file.

The checks: no 5xx anywhere (``not_a_server_error``), every status documented, every answer's content type and
body as the schema declares them. Path ids are the real ones of a prepared case (random hex ids would only ever
meet 404s); queries, headers and bodies are generated, valid and invalid. DELETE runs last, in its own pass, so it
does not remove the case the other operations read."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"


@dataclass
class Outcome:
    """One pass of Schemathesis over one service."""

    service: str
    passes: list[dict[str, Any]]
    seconds: float

    @property
    def failures(self) -> list[str]:
        out = []
        for report in self.passes:
            for failure in report.get("failures", []):
                out.append(f"{self.service}: {failure['code']} {failure['title']} in {failure['operations']}")
            for error in report.get("errors", []):
                out.append(f"{self.service}: error {json.dumps(error)[:400]}")
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "service": self.service,
            "seconds": round(self.seconds, 1),
            "operations_tested": sum(p["operations"]["tested"] for p in self.passes),
            "test_cases": sum(p["test_cases"]["generated"] for p in self.passes),
            "failures": self.failures,
            "validation_mismatch": sorted({o for p in self.passes for o in p["warnings"]["validation_mismatch"]}),
        }


def _config(tmp: Path, ids: dict[str, str]) -> Path:
    path = tmp / "schemathesis.toml"
    path.write_text("[parameters]\n" + "".join(f'"path.{k}" = "{v}"\n' for k, v in ids.items()))
    return path


def _pass(url: str, token: str, config: Path, report: Path, examples: int, *filters: str) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "schemathesis.cli", "--config-file", str(config), "--no-color", "run",
           f"{url}/openapi.json", "-H", f"Authorization: Bearer {token}", "-n", str(examples), "--checks", CHECKS,
           "--workers", "1", "--report", "json", "--report-json-path", str(report), "--seed", "14",
           "--request-timeout", "60", "--generation-database", "none", *filters]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if not report.exists():
        raise AssertionError(
            f"schemathesis wrote no report (exit {r.returncode}): {r.stdout[-3000:]}{r.stderr[-2000:]}"
        )
    result: dict[str, Any] = json.loads(report.read_text())
    result["stdout_tail"] = r.stdout[-6000:]
    return result


def fuzz(service: str, url: str, token: str, ids: dict[str, str], tmp: Path, examples: int,
         max_time_s: int | None = None) -> Outcome:  # fmt: skip
    """Every operation but DELETE with ``examples`` test cases each (with ``max_time_s``: fuzzing goes on until that
    time is spent), then DELETE."""
    config, started = _config(tmp, ids), time.monotonic()
    budget = ["--max-time", str(max_time_s)] if max_time_s else []
    passes = [_pass(url, token, config, tmp / f"{service}-main.json", examples, "--exclude-method", "DELETE", *budget)]
    passes.append(_pass(url, token, config, tmp / f"{service}-delete.json", examples, "--include-method", "DELETE"))
    return Outcome(service, passes, time.monotonic() - started)
