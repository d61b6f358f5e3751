"""The fuzzers of the imports and of the data-channel messages, run long: N inputs per target (default 2000).

    .venv/bin/python bench/fuzz.py [--examples 2000]

Reports inputs tried, outcomes by refusal code, failures (a failing input stops its target and is printed by
hypothesis, shrunk), and the time taken, into bench/results/fuzz-<date>.json."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {
    "imports (NIfTI, BIDS iEEG)": "case-service/tests/test_fuzz_imports.py",
    "data-channel messages": "proto/tests/test_messages.py",
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=2000)
    args = parser.parse_args()
    env = os.environ | {"STEREOTAX_FUZZ_EXAMPLES": str(args.examples)}
    results: dict[str, object] = {"examples_per_target": args.examples, "machine": os.uname().nodename, "targets": {}}
    failed = False
    for name, path in TARGETS.items():
        started = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", path],
                           cwd=ROOT, env=env, capture_output=True, text=True)  # fmt: skip
        seconds = time.perf_counter() - started
        outcomes = re.search(r"fuzz outcomes: (\{.*\})", r.stdout)
        summary = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""
        results["targets"][name] = {  # type: ignore[index]
            "seconds": round(seconds, 1),
            "pytest": summary,
            "outcomes": json.loads(outcomes.group(1)) if outcomes else None,
            "failures": [line for line in r.stdout.splitlines() if line.startswith(("Falsifying", "E "))][:40],
        }
        failed |= r.returncode != 0
        print(f"{name}: {summary} in {seconds:.0f} s")
    out = ROOT / "bench" / "results" / f"fuzz-{dt.datetime.now():%Y%m%d-%H%M%S}.json"
    out.write_text(json.dumps(results, indent=1, ensure_ascii=False) + "\n")
    print(f"written {out.relative_to(ROOT)}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
