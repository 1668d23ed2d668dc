#!/usr/bin/env bash
# gsj prep 5 times in a row under two CPU hogs (`yes > /dev/null` x 2): every run must pass gsj's
# records check (shards = caches) and give byte-identical shards. Usage (from the repo root):
#   bash experiments/beam-flush-race/soak.sh WORKDIR [RUNS]
# Makes WORKDIR/world (configs/world.py:quick) once, then WORKDIR/run_<i> (configs/prep.py:quick,
# kinect, Beam's default multi_processing with 2 workers); prints one line per run and a verdict.
set -euo pipefail
W=${1:?usage: soak.sh WORKDIR [RUNS]}; RUNS=${2:-5}
GSJ=${GSJ:-.venv/bin/gsj}
mkdir -p "$W"
[ -f "$W/world/world.json" ] || $GSJ world --config configs/world.py:quick --out "$W/world" >/dev/null
yes > /dev/null & H1=$!; yes > /dev/null & H2=$!
trap 'kill $H1 $H2 2>/dev/null || true' EXIT
for i in $(seq 1 "$RUNS"); do
  rm -rf "$W/run_$i"
  t0=$(date +%s)
  $GSJ prep --config configs/prep.py:quick --config.data_root="$W/world" --config.camera=kinect \
      --out "$W/run_$i" --no-progress > "$W/run_$i.log" 2>&1 || { echo "run $i: FAILED"; tail -1 "$W/run_$i.log"; exit 1; }
  echo "run $i: $(( $(date +%s) - t0 )) s, load $(cut -d' ' -f1 /proc/loadavg): $(grep '^prep kinect' "$W/run_$i.log" | cut -c1-160)"
done
.venv/bin/python - "$W" "$RUNS" <<'PY'
import hashlib, json, sys
from pathlib import Path
w, runs = Path(sys.argv[1]), int(sys.argv[2])
digests = []
for i in range(1, runs + 1):
    meta = json.loads((w / f"run_{i}" / "prep.json").read_text())
    d = w / f"run_{i}" / meta["tfds_dir"]
    digests.append(hashlib.sha256(b"".join((d / n).read_bytes() for n in sorted(meta["shards"]))).hexdigest())
print(f"{runs} runs, status done, shards byte-identical: {len(set(digests)) == 1} (sha256 {digests[0][:12]})")
sys.exit(0 if len(set(digests)) == 1 else 1)
PY
