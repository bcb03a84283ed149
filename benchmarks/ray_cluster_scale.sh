#!/usr/bin/env bash
# The fleet-size study (`agvmarl scale`) through the sweep's Ray backend on a real
# multi-process Ray cluster on this machine (`ray start --head`: a GCS server, a raylet and
# worker processes apart from the driver), checked against a local run of the same grid:
# the same episodes, decision times aside.
#
#   bash benchmarks/ray_cluster_scale.sh [WORKDIR]      (VENV=path/to/venv, default .venv)
#
# The grid, reduced: fleets of 50 and 100 AGVs, greedy, WHCA*, PIBT and one small trained
# run (iql, 20 training steps, trained here first), 2 cell seeds of 2 episodes of 100 steps:
# 16 cells. Exits non-zero if any cell's episodes.csv or the table (timing columns left
# out) differs.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
BIN=${VENV:-$REPO/.venv}/bin
export PYTHONPATH=$REPO${PYTHONPATH:+:$PYTHONPATH}  # this checkout, on the driver and workers
WORK=${1:-$(mktemp -d)}
mkdir -p "$WORK" && cd "$WORK"
agvmarl() { "$BIN/python" -m agvmarl.cli "$@"; }
if [ ! -f trained/checkpoints/model.pt ]; then
  agvmarl train --algo iql --layout small --seed 0 --preset quick --set total_steps=20 \
    --set eval_every=10 --out trained --no-progress >/dev/null
fi
grid=(--fleets 50,100 --planners greedy,whca,pibt --runs trained --episodes 2 --seeds 2
  --steps 100 --workers 2 --format png)
"$BIN/ray" start --head --num-cpus 2 --include-dashboard=false --disable-usage-stats >/dev/null
trap '"$BIN/ray" stop --force >/dev/null 2>&1 || true' EXIT
agvmarl scale "${grid[@]}" --backend ray --address auto --out cluster | grep "cells played"
"$BIN/ray" status | grep -A1 "Active:" | tail -1
agvmarl scale "${grid[@]}" --backend local --out local | grep "cells played"
"$BIN/python" - <<'PY'
import csv
import pathlib
import sys

TIMING = ("ms_per_step", "wall_ms_per_step")  # measured, not computed


def rows(path):
    out = list(csv.DictReader(path.open()))
    for row in out:
        for key in list(row):
            if key.startswith(TIMING):
                row.pop(key)
    return out


names = sorted(p.relative_to("cluster") for p in pathlib.Path("cluster").rglob("*.csv"))
differ = [n for n in names if rows("cluster" / n) != rows(pathlib.Path("local") / n)]
print(f"{len(names)} files compared (cells' episodes.csv, scale.csv), {len(differ)} differ: "
      f"{[str(n) for n in differ]}")
sys.exit(1 if differ or len(names) < 2 else 0)
PY
