#!/usr/bin/env bash
# The GPU run, in at most 8 minutes, from a fresh clone after `./dev.sh setup`, with no network:
#   1. the EGL device choice (the first hardware device, named; NVIDIA expected) and the NVENC probe;
#   2. the render tests on that GPU context;
#   3. the render bench's full grid (up to 2 x 1280 x 1440, PSNR against the float64 reference; VTK if installed);
#   4. the streaming load test: Cardboard sessions at 2 x 1280 x 1440 (2560 x 1440), 60 fps, doubled until the
#      slowest falls below 90 % of the rate;
#   5. the CPU per streamed frame by stage (bench/stream_cpu.py), today's path against the GPU's YUV conversion.
# Writes bench/results/gpu-<card>-<date>.json (the card, each step's outcome and time, the result files) next to
# each step's own results. Without a GPU (llvmpipe), or with --dry-run, every step runs in a small form that checks
# the script end to end and says so; its numbers are not GPU figures, and its step results are moved to its logs
# folder (bench/out/gpu-<date>/) so that bench/results holds only real runs and the dry run's summary.
#
#   bench/gpu.sh [--dry-run]
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
[ -x "$PY" ] || { echo "no .venv: run ./dev.sh setup first" >&2; exit 2; }
export PYTHONPATH="bench${PYTHONPATH:+:$PYTHONPATH}"
STAMP=$(date +%Y%m%d-%H%M%S)
LOGS=bench/out/gpu-$STAMP
mkdir -p "$LOGS" bench/results
STARTED=$(date +%s)

echo "== 1. EGL devices and NVENC"
timeout 30 "$PY" bench/gpu_probe.py | tee "$LOGS/probe.json" || { echo "the probe failed" >&2; exit 1; }
SOFTWARE=$("$PY" -c "import json,sys; print(int(json.load(open(sys.argv[1]))['chosen']['software']))" "$LOGS/probe.json")
DRY=0
if [ "${1:-}" = "--dry-run" ] || [ "$SOFTWARE" = 1 ]; then
  DRY=1
  echo "-- dry run: no GPU here (or --dry-run); the GPU's steps run in their small form and measure nothing to report"
fi

declare -A STATUS SECONDS_OF
step() {  # step <name> <timeout s> <command…>: its output in $LOGS/<name>.log, its outcome and time recorded
  local name=$1 limit=$2; shift 2
  echo "== $name"
  local t0; t0=$(date +%s)
  if timeout "$limit" "$@" >"$LOGS/$name.log" 2>&1; then STATUS[$name]=ok; else STATUS[$name]="failed ($?)"; fi
  SECONDS_OF[$name]=$(( $(date +%s) - t0 ))
  tail -n 3 "$LOGS/$name.log"
  echo "-- $name: ${STATUS[$name]} in ${SECONDS_OF[$name]} s"
}

step render-tests 100 "$PY" -m pytest -q -p no:cacheprovider render-service/tests
VTK=--no-vtk
"$PY" -c "import vtk" 2>/dev/null && VTK=
if [ $DRY = 1 ]; then
  step render-bench 150 "$PY" bench/render.py --dry-run --frames 1 --scenes synthetic-256 --no-vtk
  step stream-load 120 "$PY" bench/stream_load.py --size 320x180 --fps 60 --seconds 3 --max-sessions 2
  step stream-cpu 120 "$PY" bench/stream_cpu.py --frames 3 --sizes 640x320
else
  step render-bench 180 "$PY" bench/render.py --frames 10 --error-max-pixels 115200 $VTK
  step stream-load 90 "$PY" bench/stream_load.py --size 2560x1440 --fps 60 --seconds 6 --max-sessions 32
  step stream-cpu 50 "$PY" bench/stream_cpu.py --frames 12
fi

"$PY" - "$LOGS" "$STAMP" "$DRY" "$(( $(date +%s) - STARTED ))" \
  "render-tests=${STATUS[render-tests]}:${SECONDS_OF[render-tests]}" \
  "render-bench=${STATUS[render-bench]}:${SECONDS_OF[render-bench]}" \
  "stream-load=${STATUS[stream-load]}:${SECONDS_OF[stream-load]}" \
  "stream-cpu=${STATUS[stream-cpu]}:${SECONDS_OF[stream-cpu]}" <<'EOF'
import json, re, sys
from pathlib import Path
logs, stamp, dry, wall = Path(sys.argv[1]), sys.argv[2], sys.argv[3] == "1", int(sys.argv[4])
probe = json.loads((logs / "probe.json").read_text())
steps = {}
for arg in sys.argv[5:]:
    name, rest = arg.split("=", 1)
    outcome, seconds = rest.rsplit(":", 1)
    log = (logs / f"{name}.log").read_text(errors="replace")
    files = sorted(set(re.findall(r"bench/results/[\w.+-]+\.(?:json|png)", log)))
    if dry:  # a dry run's small numbers stay out of bench/results (beside its logs, which git ignores)
        files += [str(Path(f).with_suffix(".png")) for f in files if Path(f).with_suffix(".png").exists()]
        files = [str(Path(f).rename(logs / Path(f).name)) for f in sorted(set(files)) if Path(f).exists()]
    steps[name] = {"outcome": outcome, "seconds": int(seconds), "results": files, "last_line": log.strip().splitlines()[-1:] }
card = probe["chosen"]["renderer"]
summary = {"card": card, "nvidia": probe["nvidia"], "h264_encoder": probe["h264"], "egl_devices": probe["devices"],
           "dry_run": dry, "wall_s": wall, "steps": steps, "logs": str(logs)}
slug = re.sub(r"[^A-Za-z0-9]+", "-", card).strip("-").lower()[:40]
out = Path("bench/results") / f"gpu-{'dry-' if dry else ''}{slug}-{stamp}.json"
out.write_text(json.dumps(summary, indent=1) + "\n")
print(f"written {out} ({wall} s)")
sys.exit(0 if all(s["outcome"] == "ok" for s in steps.values()) else 1)
EOF
