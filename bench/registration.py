"""Registration benchmark: time against target registration error (TRE) of the rigid CT → MR engine.

Run from the repository root:

    .venv/bin/python bench/registration.py [--runs 3] [--quick]

The pair is the demo case's: fixed = the real Colin27 T1 (1 mm), moving = the demo's synthetic CT (0.5×0.5×1.5 mm,
12° tilt, metal contacts and streaks) resampled at full resolution under a known rigid transform by the accuracy
oracle (``case-service/tests/registration_oracle.py``). Two offsets: 25 mm / 20° (every setting) and 40 mm / 30°
(the settings marked for it). Each setting runs ``--runs`` times with seeds 1, 2, 3, …; the table gives the median
and the spread (min–max) of seconds and of the TRE (mean and max over the T1's brain voxels and the 110 contacts).
The engine gets the full-resolution CT, as the API gives it, and averages it to its working resolution itself.
Results: ``bench/results/registration-cpu-<date>.json`` and, with matplotlib, a plot of seconds against max TRE
next to it. Numbers, never pass/fail; the issue's target is ≤ 20 s at ≤ 1 mm max TRE for the demo pair.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import benchlib
import numpy as np
import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "case-service" / "tests"))

import registration_oracle as ro  # noqa: E402

from case_service.demo_case import COLIN27, build_demo_subject  # noqa: E402
from case_service.registration.engine import Grid, Options, register  # noqa: E402
from stereotax_proto.errors import ImportRefused  # noqa: E402

RESULTS = HERE / "results"

# The stock setting of ITK's examples (and of the data-sources note): every other row changes one or two things.
BASE: dict[str, Any] = {"shrink": (4, 2, 1), "smoothing_mm": (2.0, 1.0, 0.0), "sampling": 0.05, "bins": 50}
# (label, changes to BASE, also run on the 40 mm / 30° pair)
SETTINGS: list[tuple[str, dict[str, Any], bool]] = [
    ("stock: shrink 4/2/1, 5 %, 50 bins", {}, True),
    ("shrink 8/4/2/1", {"shrink": (8, 4, 2, 1), "smoothing_mm": (4.0, 2.0, 1.0, 0.0)}, False),
    ("shrink 8/4/2", {"shrink": (8, 4, 2), "smoothing_mm": (4.0, 2.0, 1.0)}, True),
    ("shrink 4/2", {"shrink": (4, 2), "smoothing_mm": (2.0, 1.0)}, True),
    ("shrink 2/1", {"shrink": (2, 1), "smoothing_mm": (1.0, 0.0)}, False),
    ("shrink 4", {"shrink": (4,), "smoothing_mm": (2.0,)}, False),
    ("sampling 1 %", {"sampling": 0.01}, True),
    ("sampling 2 %", {"sampling": 0.02}, True),
    ("sampling 10 %", {"sampling": 0.10}, False),
    ("sampling 20 %", {"sampling": 0.20}, False),
    ("shrink 4/2, sampling 2 %", {"shrink": (4, 2), "smoothing_mm": (2.0, 1.0), "sampling": 0.02}, False),
    ("bins 32", {"bins": 32}, False),
    ("bins 64", {"bins": 64}, False),
    ("bins 100", {"bins": 100}, False),
    ("sampling 2 %, bins 100", {"sampling": 0.02, "bins": 100}, False),
    ("sampling 2 %, no rotation search", {"sampling": 0.02, "search_deg": 0.0}, True),
    ("sampling 2 %, full resolution (working 0.5 mm)", {"sampling": 0.02, "working_mm": 0.5}, False),
]
QUICK = {"stock: shrink 4/2/1, 5 %, 50 bins", "shrink 4/2", "sampling 2 %"}


def pairs(root: Path) -> tuple[ro.Volume, list[tuple[str, ro.Volume, np.ndarray]], np.ndarray, np.ndarray]:
    """The fixed T1, the two moving CTs with their true transforms, the brain voxels and the contacts."""
    subject = build_demo_subject(root, duration_s=10, sfreq=300, seed=7)
    t1 = ro.load(COLIN27)
    ct = ro.load(subject.ct)
    centre = ro.world(t1.affine, [(np.array(t1.data.shape) - 1) / 2])[0]
    cases = []
    for label, axis, angle, shift in [
        ("25 mm / 20°", (1.0, 1.0, 0.5), 20.0, (15.0, -12.0, 16.0)),
        ("40 mm / 30°", (0.3, 1.0, 0.2), 30.0, (24.0, -20.0, 25.0)),
    ]:
        true = ro.about_axis(axis, angle, shift, centre)
        cases.append((label, ro.moving_case(ct, true), true))
    return t1, cases, ro.brain_points(t1), ro.contacts(subject.electrodes)


def measure(t1: ro.Volume, moving: ro.Volume, true: np.ndarray, options: Options, brain: np.ndarray,
            contacts: np.ndarray) -> dict[str, Any]:  # fmt: skip
    """One registration: seconds, TRE, iterations, metric, warnings, or the refusal."""
    load = os.getloadavg()[0]
    marks: dict[str, float] = {}

    def progress(fraction: float, message: str) -> None:
        marks.setdefault(message.split(" (")[0].split(",")[0], time.perf_counter())

    started = time.perf_counter()
    try:
        result = register(
            Grid(t1.data, t1.affine, t1.slope, t1.inter, "MR"),
            Grid(moving.data, moving.affine, moving.slope, moving.inter, "CT"),
            options,
            progress,
        )
    except ImportRefused as e:
        return {"seconds": time.perf_counter() - started, "refused": e.code, "load": load}
    err = ro.tre(result.matrix, true, brain, contacts)
    stages = {"prepare_s": marks["checking the overlap"] - started,
              "start_s": marks["level 1 of " + str(len(options.shrink))] - marks["checking the overlap"]}  # fmt: skip
    return {"seconds": result.seconds, "iterations": result.iterations, "metric": result.metric,
            "overlap": result.overlap, "warnings": result.warnings, "load": load, **stages, **asdict(err)}  # fmt: skip


def summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median and min–max of seconds and TRE over the runs that were not refused."""
    ok = [r for r in runs if "refused" not in r]
    out: dict[str, Any] = {"runs": len(runs), "refused": len(runs) - len(ok)}
    for key in (
        "seconds",
        "prepare_s",
        "start_s",
        "brain_mean",
        "brain_max",
        "contacts_mean",
        "contacts_max",
        "iterations",
    ):
        values = [float(r[key]) for r in ok]
        if values:
            out[key] = {"median": statistics.median(values), "min": min(values), "max": max(values)}
    return out


def _cell(s: dict[str, Any], key: str) -> str:
    return f"{s[key]['median']:.2f} ({s[key]['min']:.2f}–{s[key]['max']:.2f})"


def table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'pair':<12} {'setting':<48} {'seconds':>17} {'start s':>7} {'brain mean / max mm':>26} "
            f"{'contacts mean/max':>18} its")  # fmt: skip
    lines = [head, "-" * len(head)]
    for row in rows:
        s = row["summary"]
        if "seconds" not in s or "brain_mean" not in s:
            lines.append(f"{row['pair']:<12} {row['setting']:<48} refused {s['refused']}/{s['runs']}")
            continue

        name = row["setting"] + (" *" if row.get("engine_default") else "")
        lines.append(
            f"{row['pair']:<12} {name:<48} {_cell(s, 'seconds'):>17} {s['start_s']['median']:>7.2f} "
            f"{s['brain_mean']['median']:>8.3f} / {_cell(s, 'brain_max'):<18} "
            f"{s['contacts_mean']['median']:>6.3f} / {s['contacts_max']['median']:.3f}  "
            f"{s['iterations']['median']:.0f}" + (f"  refused {s['refused']}" if s["refused"] else "")
        )
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], path: Path) -> bool:
    """Seconds against max TRE (median, min–max bars), one point per setting and pair; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(10, 6.5))
    for pair, marker in (("25 mm / 20°", "o"), ("40 mm / 30°", "s")):
        for row in (r for r in rows if r["pair"] == pair and "brain_max" in r["summary"]):
            s = row["summary"]
            worst = {k: max(s["brain_max"][k], s["contacts_max"][k]) for k in ("median", "min", "max")}
            x, y = s["seconds"]["median"], worst["median"]
            ax.errorbar(x, y, xerr=[[x - s["seconds"]["min"]], [s["seconds"]["max"] - x]],
                        yerr=[[y - worst["min"]], [worst["max"] - y]], fmt=marker, capsize=3)  # fmt: skip
            ax.annotate(f"{row['setting']} ({pair.split()[0]} mm)", (x, y), fontsize=7, xytext=(4, 3),
                        textcoords="offset points")  # fmt: skip
    ax.axhline(1.0, color="grey", linestyle="--", linewidth=0.8)
    ax.axvline(20.0, color="grey", linestyle="--", linewidth=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("seconds per registration (median, min–max)")
    ax.set_ylabel("max TRE over brain voxels and contacts, mm (median, min–max)")
    ax.set_title("Rigid CT → MR registration, demo pair: time against error")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=3, help="runs per setting (seeds 1..runs)")
    parser.add_argument("--quick", action="store_true", help=f"only {sorted(QUICK)}")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        t1, cases, brain, contacts = pairs(Path(tmp))
        print(f"pairs built in {time.perf_counter() - started:.1f} s; moving CT {cases[0][1].data.shape}", flush=True)
    rows: list[dict[str, Any]] = []
    for label, kwargs, hard in SETTINGS:
        if args.quick and label not in QUICK:
            continue
        for pair, moving, true in cases if hard else cases[:1]:
            options = Options(**{**BASE, **kwargs})
            runs = [measure(t1, moving, true, replace(options, seed=seed), brain, contacts)
                    for seed in range(1, args.runs + 1)]  # fmt: skip
            rows.append({"pair": pair, "setting": label, "options": asdict(options), "runs": runs,
                         "engine_default": options == Options(), "summary": summary(runs)})  # fmt: skip
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    stamp = datetime.now(UTC).strftime("%Y%m%d")
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"registration-cpu-{stamp}.json"
    machine = benchlib.machine(simpleitk=sitk.Version_VersionString(), numpy=np.__version__)
    out.write_text(json.dumps({"machine": machine, "date": stamp, "rows": rows}, indent=1, default=str) + "\n")
    print(
        "\n"
        + table(rows)
        + "\n* = the engine's default Options; start s = overlap check, centres of mass and rotation search"
    )
    print(f"\nwritten {out}")
    png = out.with_suffix(".png")
    print(f"plot {png}" if plot(rows, png) else "matplotlib is not installed: no plot")


if __name__ == "__main__":
    main()
