"""Schemathesis against both services, run long: N test cases per API operation (default 300) and fuzzing for a time
budget per service (default 240 s), every operation of both OpenAPI documents with a real case, as
``tests/test_api_fuzz.py`` does in CI with 12 and no budget.

    .venv/bin/python bench/api_fuzz.py [--examples 300] [--max-time 240]

Reports per service: operations tested, test cases, failures (5xx, undocumented status, content type or body not as
declared), the operations whose generated inputs the service mostly refused, and the time taken, into
bench/results/api-fuzz-<date>.json."""

from __future__ import annotations

import argparse
import ast
import datetime as dt
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=300)
    parser.add_argument("--max-time", type=int, default=240, help="seconds of fuzzing per service (0: none)")
    args = parser.parse_args()
    env = os.environ | {"STEREOTAX_API_FUZZ_EXAMPLES": str(args.examples),
                        "STEREOTAX_API_FUZZ_MAX_TIME_S": str(args.max_time)}  # fmt: skip
    started = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", "tests/test_api_fuzz.py"],
                       cwd=ROOT, env=env, capture_output=True, text=True)  # fmt: skip
    services = [ast.literal_eval(m) for m in re.findall(r"api fuzz [\w-]+: (\{.*\})", r.stdout)]
    results = {"examples_per_operation": args.examples, "max_time_s_per_service": args.max_time, "machine": os.uname().nodename, "cpus": os.cpu_count(),
               "seconds": round(time.perf_counter() - started, 1), "pytest": r.stdout.strip().splitlines()[-1],
               "services": services}  # fmt: skip
    if r.returncode != 0:
        results["failure_output"] = r.stdout[-8000:]
    for s in services:
        print(f"{s['service']}: {s['operations_tested']} operations, {s['test_cases']} test cases, "
              f"{len(s['failures'])} failures in {s['seconds']:.0f} s")  # fmt: skip
    out = ROOT / "bench" / "results" / f"api-fuzz-{dt.datetime.now():%Y%m%d-%H%M%S}.json"
    out.write_text(json.dumps(results, indent=1, ensure_ascii=False) + "\n")
    print(f"written {out.relative_to(ROOT)}")
    return r.returncode


if __name__ == "__main__":
    raise SystemExit(main())
