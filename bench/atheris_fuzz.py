"""Coverage-guided fuzzing of the parsers with Atheris, run long: N executions per target (default 100 000).

    nice -n 10 .venv/bin/python bench/atheris_fuzz.py [--target NAME|all] [--runs 100000] [--max-len BYTES]

The targets are those of ``tests/fuzz/targets.py`` (NIfTI, EDF, BrainVision .vhdr/.vmrk, the BIDS sidecars, the
data-channel messages). Each runs in its own subprocess under libFuzzer (``atheris.Setup`` + ``atheris.Fuzz``), the
project's packages and the parser modules they call instrumented for coverage (``atheris.instrument_imports``), one
target after the other. The fuzzer works on a copy of the checked-in corpus under ``bench/out/atheris/<target>/``:
the checked-in corpus only gains the inputs copied there on purpose (a crash's input, once fixed).

Besides libFuzzer's byte mutations, a share of the mutations are structure-aware (``mutate``): digit runs grown to
thousands of digits, slices repeated, JSON escapes and separators inserted; without them 10^5 runs seldom reach
length-dependent bugs such as Python's 4300-digit limit.

A crash is any exception but the domain refusal. The run goes on past it: the subprocess is restarted with the
crash's signature (exception type and the innermost project frame) known, so the search continues for other ones.
Reports per target: executions, libFuzzer's coverage counters (cov: edges, ft: features), corpus size, unique crashes
with their inputs, exec/s and wall time, into bench/results/atheris-<date>.json. Numbers only: the script never
passes or fails on time."""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out" / "atheris"
RESULTS = HERE / "results"
PROGRESS_EVERY = 500
MAX_RESTARTS = 25
# Modules instrumented for coverage feedback, per target: the project's, and the readers the target's input reaches.
PROJECT = ["case_service", "stereotax_proto", "fuzz"]
READERS = {
    "nifti": ["nibabel.nifti1", "nibabel.nifti2", "nibabel.orientations", "nibabel.quaternions"],
    "edf": ["mne.io.edf"],
    "vhdr": ["mne.io.brainvision"],
    "vmrk": ["mne.io.brainvision"],
    "messages": ["jsonschema"],
}


# Tokens the structure-aware mutations insert: JSON escapes and constants that are not text or not finite, TSV and
# header separators, a BOM, bytes that are not UTF-8.
TOKENS = (b"\\ud800", b"\\udfff", b"\\u0000", b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-0", b"1e-320",
          b"\t", b"\n", b"\r\n", b"\x00", b"\xef\xbb\xbf", b"\xff\xfe", b"n/a", b"[", b"{", b'"', b",", b"=", b"\\1")  # fmt: skip
DOMAIN_MUTATIONS = 0.2  # share of mutations that are structure-aware; the rest are libFuzzer's own


def mutate(data: bytes, max_size: int, seed: int) -> bytes:
    """libFuzzer's mutation, and now and then one it seldom makes by chance: a run of digits (or of one byte) made
    2 to 64 times longer (over-long numbers, deep nesting, long text), a slice repeated, or a token inserted."""
    import random

    import atheris

    rng = random.Random(seed)
    if not data or rng.random() >= DOMAIN_MUTATIONS:
        return bytes(atheris.Mutate(data, max_size))
    i, kind = rng.randrange(len(data)), rng.randrange(3)
    if kind == 0:
        same = (lambda b: 48 <= b <= 57) if 48 <= data[i] <= 57 else (lambda b: b == data[i])
        a, z = i, i + 1
        while a > 0 and same(data[a - 1]):
            a -= 1
        while z < len(data) and same(data[z]):
            z += 1
        out = data[:a] + data[a:z] * rng.randint(2, 64) + data[z:]
    elif kind == 1:
        z = min(len(data), i + rng.randint(1, 16))
        out = data[:i] + data[i:z] * rng.randint(2, 32) + data[z:]
    else:
        out = data[:i] + rng.choice(TOKENS) + data[i:]
    return out[:max_size]


def signature(exc: BaseException) -> str:
    """A crash's identity: exception type and where it was raised (the innermost frame of the project, else the
    innermost frame), so the same bug reached by different inputs counts once."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if "/src/case_service/" in f.filename or "/src/stereotax_proto/" in f.filename]
    frame = (ours or frames or [None])[-1]
    where = f"{_short(frame.filename)}:{frame.name}" if frame is not None else "?"
    return f"{type(exc).__name__} at {where}"


def _short(filename: str) -> str:
    for marker in ("/src/", "/site-packages/", "/tests/"):
        if marker in filename:
            return filename.split(marker, 1)[1]
    return Path(filename).name


# --- the subprocess: one target under libFuzzer ---------------------------------------------------------------


def worker(name: str, out: Path, fuzzer_args: list[str]) -> None:
    import importlib
    import warnings

    import atheris

    sys.path[:0] = [str(ROOT / "tests")]
    warnings.simplefilter("ignore")  # readers' warnings about odd inputs are expected, and slow when printed
    with atheris.instrument_imports(include=PROJECT + READERS.get(name, [])):
        from fuzz import targets

        for module in READERS.get(name, []):
            importlib.import_module(module)
    target = targets.TARGETS[name]
    known = set(json.loads(os.environ.get("STX_FUZZ_KNOWN", "[]")))
    crashes = out / "crashes"
    count, first = [0], [0.0]

    def progress() -> None:
        (out / "progress").write_text(json.dumps({"executions": count[0], "seconds": time.perf_counter() - first[0]}))

    def one(data: bytes) -> None:
        count[0] += 1
        if count[0] == 1:
            first[0] = time.perf_counter()
        if count[0] % PROGRESS_EVERY == 0:
            progress()
        try:
            target(data)
        except Exception as exc:
            sig = signature(exc)
            if sig in known:
                return  # found earlier in this run: search on for others
            digest = hashlib.sha1(data).hexdigest()
            crash = {"signature": sig, "exception": type(exc).__name__, "message": str(exc)[:500],
                     "traceback": traceback.format_exc()[-4000:], "input_sha1": digest, "input_len": len(data),
                     "at_execution": count[0]}  # fmt: skip
            (crashes / f"{digest}.json").write_text(json.dumps(crash, indent=1))
            (crashes / f"input-{digest}").write_bytes(data)
            progress()
            raise

    atheris.Setup([sys.argv[0], *fuzzer_args], one, custom_mutator=mutate)
    atheris.Fuzz()


# --- the driver ---------------------------------------------------------------------------------------------


def run_target(name: str, runs: int, max_len: int, keep_corpus: bool, len_control: int) -> dict[str, Any]:
    """Fuzz one target for ``runs`` executions, restarting past each new crash; returns its numbers."""
    out = OUT / name
    corpus, crashes = out / "corpus", out / "crashes"
    if not keep_corpus:
        shutil.rmtree(out, ignore_errors=True)
    if not corpus.exists():
        shutil.copytree(ROOT / "tests" / "fuzz" / "corpus" / name, corpus)
    crashes.mkdir(parents=True, exist_ok=True)
    start_files = len(list(corpus.iterdir()))
    known: dict[str, dict[str, Any]] = {}
    executions, fuzz_s, restarts, stats, events = 0, 0.0, 0, {}, []
    started = time.perf_counter()
    while executions < runs and restarts <= MAX_RESTARTS:
        (out / "progress").write_text(json.dumps({"executions": 0, "seconds": 0.0}))
        args = [f"-atheris_runs={runs - executions}", f"-max_len={max_len}", f"-len_control={len_control}",
                "-timeout=60", "-rss_limit_mb=6144",
                f"-artifact_prefix={crashes}/", str(corpus)]  # fmt: skip
        env = os.environ | {"STX_FUZZ_KNOWN": json.dumps(sorted(known))}
        with (out / f"fuzz-{restarts}.log").open("w") as log:
            proc = subprocess.run([sys.executable, __file__, "--worker", name, "--out", str(out), "--", *args],
                                  cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, check=False)  # fmt: skip
        text = (out / f"fuzz-{restarts}.log").read_text(errors="replace")
        stats = _libfuzzer_stats(text) or stats
        progress = json.loads((out / "progress").read_text())
        done = re.search(r"^Done (\d+) in", text, re.MULTILINE)  # atheris' count at the end of -atheris_runs
        executions += int(done.group(1)) if done and proc.returncode == 0 else progress["executions"]
        fuzz_s += progress["seconds"]
        new = [c for c in _crashes(crashes) if c["signature"] not in known]
        for c in new:
            known[c["signature"]] = c
        if proc.returncode == 0:
            break
        if not new:  # no Python exception: libFuzzer's own finding (timeout, out of memory) or a failed start
            kind = re.search(r"ERROR: libFuzzer: ([\w-]+)", text)
            events.append({"returncode": proc.returncode, "libfuzzer": kind.group(1) if kind else None,
                           "log_tail": text[-1500:]})  # fmt: skip
            if kind is None:
                break
        restarts += 1
    return {
        "executions": executions,
        "wall_s": round(time.perf_counter() - started, 1),  # with each subprocess' start (imports, instrumentation)
        "fuzz_s": round(fuzz_s, 1),  # from the first execution to the last
        "exec_per_s": round(executions / fuzz_s, 1) if fuzz_s else None,
        "max_len": max_len,
        "len_control": len_control,
        "coverage": {k: stats.get(k) for k in ("cov", "ft")},
        "corpus": {
            "start_files": start_files,
            "end_files": len(list(corpus.iterdir())),
            "end_bytes": sum(p.stat().st_size for p in corpus.iterdir()),
        },
        "restarts": restarts,
        "unique_crashes": len(known),
        "crashes": [
            {k: c[k] for k in ("signature", "message", "input_sha1", "input_len", "at_execution")}
            | {"input": str((crashes / f"input-{c['input_sha1']}").relative_to(ROOT))}
            for c in known.values()
        ],
        "libfuzzer_events": events,
    }


def _libfuzzer_stats(text: str) -> dict[str, Any]:
    """The last status line's cov/ft/corp, and libFuzzer's final stats when it printed them."""
    stats: dict[str, Any] = {}
    status = re.findall(r"^#(\d+)\s+\w+\s+cov: (\d+) ft: (\d+) corp: (\d+)/(\S+)", text, re.MULTILINE)
    if status:
        last = status[-1]
        stats.update(status_execs=int(last[0]), cov=int(last[1]), ft=int(last[2]), corp_units=int(last[3]))
    for key, value in re.findall(r"^stat::(\w+):\s+(\d+)", text, re.MULTILINE):
        stats[key] = int(value)
    return stats


def _crashes(folder: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--target", default="all", help="a target name of tests/fuzz/targets.py, or all")
    parser.add_argument("--runs", type=int, default=100_000, help="executions per target")
    parser.add_argument("--max-len", type=int, default=None, help="longest input (default: the target's MAX_LEN)")
    parser.add_argument("--len-control", type=int, default=0,
                        help="libFuzzer's growth rate of the length limit; 0 (default): up to max-len from the start, "
                        "so that length-dependent bugs (over-long numbers, messages) are within reach of 10^5 runs")  # fmt: skip
    parser.add_argument("--keep-corpus", action="store_true", help="go on from the working corpus of a former run")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args, rest = parser.parse_known_args()
    if args.worker:
        worker(args.worker, args.out, [a for a in rest if a != "--"])
        return 0
    sys.path[:0] = [str(ROOT / "tests"), str(HERE)]
    import atheris
    import benchlib
    from fuzz.targets import MAX_LEN, TARGETS

    names = list(TARGETS) if args.target == "all" else [args.target]
    results: dict[str, Any] = {"date": dt.datetime.now().isoformat(timespec="seconds"), "runs_per_target": args.runs,
                               "machine": benchlib.machine(atheris=_version("atheris", atheris)), "targets": {}}  # fmt: skip
    for name in names:
        numbers = run_target(name, args.runs, args.max_len or MAX_LEN[name], args.keep_corpus, args.len_control)
        results["targets"][name] = numbers
        print(f"{name}: {numbers['executions']:,} executions in {numbers['wall_s']:.0f} s "
              f"({numbers['exec_per_s']} exec/s), cov {numbers['coverage']['cov']}, ft {numbers['coverage']['ft']}, "
              f"corpus {numbers['corpus']['end_files']} files, {numbers['unique_crashes']} unique crash(es)", flush=True)  # fmt: skip
        for crash in numbers["crashes"]:
            print(f"    {crash['signature']}: {crash['message'][:160]} ({crash['input']})")
    RESULTS.mkdir(exist_ok=True)
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    suffix = "" if args.target == "all" else f"-{args.target}"
    path = RESULTS / f"atheris-{stamp}{suffix}.json"
    path.write_text(json.dumps(results, indent=1, ensure_ascii=False) + "\n")
    print(f"written {path.relative_to(ROOT)}")
    return 0


def _version(dist: str, module: Any) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return str(getattr(module, "__version__", "unknown"))


if __name__ == "__main__":
    raise SystemExit(main())
