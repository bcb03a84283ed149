#!/usr/bin/env bash
# The sweep's Ray backend against a real multi-process Ray cluster on this machine
# (`ray start --head`: a GCS server, a raylet and worker processes apart from the driver),
# checked against a local run of the same grid: the same run files, wall times aside.
#
#   bash benchmarks/ray_cluster_check.sh [WORKDIR]
#
# The grid: PIBT and greedy on generated warehouses with 50 and 100 AGVs, 2 seeds each,
# 200-step episodes. Exits non-zero if any metrics.csv or episodes.csv differs.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=$PWD/.venv/bin
WORK=${1:-$(mktemp -d)}
mkdir -p "$WORK" && cd "$WORK"
"$BIN/agvmarl" layout generate --block-rows 5 --block-cols 6 --stations 3 --chargers 50 \
  --out fleet50.txt >/dev/null
"$BIN/agvmarl" layout generate --block-rows 9 --block-cols 10 --stations 6 --chargers 100 \
  --out fleet100.txt >/dev/null
grid=(--algos planner:pibt,planner:greedy --layouts fleet50.txt,fleet100.txt --seeds 2
  --workers 2 --set env.max_steps=200)
"$BIN/ray" start --head --num-cpus 2 --include-dashboard=false --disable-usage-stats >/dev/null
trap '"$BIN/ray" stop --force >/dev/null 2>&1 || true' EXIT
"$BIN/agvmarl" sweep "${grid[@]}" --backend ray --address auto --out cluster | tail -1
"$BIN/ray" status | grep -A1 "Active:" | tail -1
"$BIN/agvmarl" sweep "${grid[@]}" --backend local --out local | tail -1
"$BIN/python" - <<'PY'
import csv
import pathlib
import sys

def rows(path):
    out = list(csv.DictReader(path.open()))
    for row in out:
        row.pop("wall_time_s", None)  # the one column that measures, not computes
    return out

names = sorted(p.relative_to("cluster") for p in pathlib.Path("cluster").rglob("*.csv"))
differ = [n for n in names if rows("cluster" / n) != rows(pathlib.Path("local") / n)]
print(f"{len(names)} run files compared, {len(differ)} differ: {[str(n) for n in differ]}")
sys.exit(1 if differ or not names else 0)
PY
