#!/usr/bin/env bash
# The example scenes on the MJX engine on one GPU (issue 14's "the same on MJX on a GPU"), one
# process per scene side by side (each takes a fifth of the GPU's memory; compilation is CPU-bound).
# Run on a device machine from the repository root, after `. benchmarks/device_setup.sh` and with
# the factory wheels (`bash benchmarks/device_wheels.sh factory`):
#   bash benchmarks/scenes_gpu.sh OUT_DIR [WORLDS] [EPISODES] [DURATION_S]
# ENGINE=cpu runs the same on the cpu engine (a check of the script itself on any machine).
# The drawer scene first records its own library (`library record --scene`, cpu engine) as in
# RESULTS.md. For each scene OUT_DIR gets <scene>.log (generate's output), <scene>.inspect
# (`radar-mjx inspect` of the run) and <scene>.summary.json (the run's summary).
set -uo pipefail
out=${1:?usage: scenes_gpu.sh OUT_DIR [WORLDS] [EPISODES] [DURATION_S]}
worlds=${2:-64}; episodes=${3:-64}; duration_s=${4:-240}
repo=${RADAR_REPO:?source benchmarks/device_setup.sh first (or set RADAR_REPO to the checkout)}
mkdir -p "$out"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.2
one() {
  local s=$1 extra=()
  cd /tmp || return 1
  if [ "$s" = drawer_and_block ]; then
    rm -rf /tmp/lib_drawer
    python3 -m radar_mjx.cli library record --scene "$repo/examples/scenes/$s.toml" --root /tmp/lib_drawer \
      --task open_lid.cabinet > "$out/$s.library.log" 2>&1 || return 1
    extra=(--library /tmp/lib_drawer)
  fi
  rm -rf "/tmp/run_$s"
  local t0=$SECONDS
  python3 -m radar_mjx.cli generate --scene "$repo/examples/scenes/$s.toml" "${extra[@]}" \
    --engine "${ENGINE:-mjx}" --worlds "$worlds" --episodes "$episodes" --duration-s "$duration_s" --seed 0 \
    --out "/tmp/run_$s" > "$out/$s.log" 2>&1
  echo "generate rc $? wall $((SECONDS - t0)) s" >> "$out/$s.log"
  python3 -m radar_mjx.cli inspect "/tmp/run_$s" > "$out/$s.inspect" 2>&1
  cp "/tmp/run_$s/summary.json" "$out/$s.summary.json" 2>/dev/null
}
for s in tray_and_blocks box_and_target mug_bowl_block drawer_and_block; do one "$s" & done
wait
