#!/usr/bin/env bash
# One GPU window of policy training and evaluation (issue 22), run unchanged on a bare lent machine.
#
#   here, once:    bash benchmarks/device_wheels.sh factory          # wheels into .whl/ (git-ignored)
#   device call:   bash benchmarks/gpu_window.sh "$OUT"               # carry: [".whl", ".window"]
#   after it:      mkdir -p .window && cp <returned ip_s.npz> .window/ # the next bare machine starts from it
#
# Stages, each skipped when /tmp/gpu_window already holds its result, so a second call on a machine
# that is still warm continues where the last one stopped (checkpoint, finished tasks):
#   train    python -m radar_mjx.policy.train: resumes /tmp/gpu_window/ckpt, else starts from INIT
#            (default .window/ip_s.npz, else the shipped policy/assets/ip_s.npz, else from scratch
#            with PRETRAIN encoder steps); its time budget is what the window leaves after EVAL_S.
#            The trainer evaluates the weights it writes (held-out pseudo-tasks, and HELDOUT demos).
#   closed   benchmarks/policy_eval.py --parts closed_loop --compare-retarget, ROLLOUTS per task,
#            one task per call of it (--resume skips tasks already in the JSON); stops starting new
#            tasks when the window is nearly over.
#   speed    benchmarks/policy_throughput.py at SPEED_WORLDS, bfloat16, K and cloud-size variants.
# OUT_DIR gets at most 8 files: ip_s.npz (bf16 weights, < 16 MiB), train_log.jsonl,
# train_summary.json, policy_eval.json, policy_throughput.json, window.json (stages, times, config).
#
# Environment (defaults in brackets):
#   WINDOW_S [560] wall budget of this call (s)   EVAL_S [200] reserved for closed + speed
#   STEPS [150000] policy steps of the cosine schedule (38M samples: several windows)
#   DATA [policy/assets/indomain.npz,policy/assets/taskdata.npz: those that exist]  REAL_FRAC [0.5]
#   HELDOUT [policy/assets/indomain_heldout.npz if it exists]   MODEL [ip_s]   PRETRAIN [4000]
#   TASKS [the ten tasks]  ROLLOUTS [100]  SPEED_WORLDS [4096]  SETUP [1: source device_setup.sh]
#   TRAIN_ARGS extra trainer flags, e.g. "--tasks-per-step 8" for a CPU check
# A check of the script on the CPU (a few minutes; no GPU, no wheels):
#   SETUP=0 MODEL=tiny STEPS=50 PRETRAIN=0 WINDOW_S=1200 EVAL_S=600 TASKS=push_block ROLLOUTS=2 \
#     SPEED_WORLDS=8 TRAIN_ARGS="--tasks-per-step 8 --eval-tasks 4 --compile-reserve-s 30" \
#     bash benchmarks/gpu_window.sh /tmp/gw_check
set -uo pipefail
out=${1:?usage: gpu_window.sh OUT_DIR}
repo=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$out" && out=$(cd "$out" && pwd)
t_start=$SECONDS
WINDOW_S=${WINDOW_S:-560}; EVAL_S=${EVAL_S:-200}; STEPS=${STEPS:-150000}; REAL_FRAC=${REAL_FRAC:-0.5}
MODEL=${MODEL:-ip_s}; PRETRAIN=${PRETRAIN:-4000}; ROLLOUTS=${ROLLOUTS:-100}; SPEED_WORLDS=${SPEED_WORLDS:-4096}
TASKS=${TASKS:-container_cup,container_block,container_laptop,push_block,stack_block,close_box,open_box,laptop_cup_tray,push_stack_blocks,close_open_box}
state=/tmp/gpu_window
mkdir -p "$state"
left() { echo $((WINDOW_S - (SECONDS - t_start))); }
note() { echo "gpu_window: $*" >&2; echo "{\"t\": $((SECONDS - t_start)), \"note\": \"$*\"}" >> "$state/window.jsonl"; }

if [ "${SETUP:-1}" = 1 ]; then
  cd "$repo" && . benchmarks/device_setup.sh || { note "setup failed"; exit 1; }
else
  export RADAR_REPO="$repo" PYTHONUNBUFFERED=1
fi
cd /tmp || exit 1   # python -m from the repo root would import its bare radar_mjx/ (see device_setup.sh)

existing() { local keep=() f; IFS=, read -ra fs <<< "$1"; for f in "${fs[@]}"; do [ -f "$repo/$f" ] && keep+=("$repo/$f"); done
             (IFS=,; echo "${keep[*]}"); }
DATA=${DATA:-$(existing policy/assets/indomain.npz,policy/assets/taskdata.npz)}
HELDOUT=${HELDOUT:-$(existing policy/assets/indomain_heldout.npz)}
if [ -z "${INIT+x}" ]; then
  INIT=""
  for f in "$repo/.window/ip_s.npz" "$repo/policy/assets/ip_s.npz"; do [ -f "$f" ] && { INIT=$f; break; }; done
fi

# ---- train ----------------------------------------------------------------------------------
budget=$(( $(left) - EVAL_S ))
if [ "$budget" -gt 60 ]; then
  args=(--ckpt-dir "$state/ckpt" --weights-dir "$state/weights" --model "$MODEL" --steps "$STEPS"
        --pretrain-steps "$PRETRAIN" --eval-every 4000 --time-budget-s "$budget" --compile-cache-dir /tmp/jaxcache)
  [ -n "$DATA" ] && args+=(--real-demos "$DATA" --real-frac "$REAL_FRAC")
  [ -n "$HELDOUT" ] && args+=(--heldout-demos "$HELDOUT")
  [ -n "$INIT" ] && args+=(--init-weights "$INIT")
  note "train: budget ${budget} s, init ${INIT:-none}, data ${DATA:-none}, heldout ${HELDOUT:-none}"
  # shellcheck disable=SC2086
  python3 -m radar_mjx.policy.train "${args[@]}" ${TRAIN_ARGS:-} > "$state/train_summary.json" 2> "$state/train.err"
  rc=$?
  note "train: rc $rc"
  [ $rc -ne 0 ] && tail -20 "$state/train.err" >&2
else
  note "train: skipped, ${budget} s left for it"
fi
weights="$state/weights/ip_s.npz"
[ -f "$weights" ] && cp "$weights" "$out/ip_s.npz"
[ -f "$state/ckpt/log.jsonl" ] && cp "$state/ckpt/log.jsonl" "$out/train_log.jsonl"
[ -f "$state/train_summary.json" ] && cp "$state/train_summary.json" "$out/train_summary.json"

# ---- closed loop, one task at a time ----------------------------------------------------------
if [ -f "$weights" ]; then
  IFS=, read -ra tlist <<< "$TASKS"
  for t in "${tlist[@]}"; do
    if [ "$(left)" -lt 90 ]; then note "closed: stopped before $t, $(left) s left"; break; fi
    python3 "$repo/benchmarks/policy_eval.py" --weights "$weights" --parts closed_loop --tasks "$t" \
      --rollouts "$ROLLOUTS" --compare-retarget --resume --out "$state/policy_eval.json" >> "$state/eval.log" 2>&1 \
      || note "closed: $t rc $?"
  done
  [ -f "$state/policy_eval.json" ] && cp "$state/policy_eval.json" "$out/policy_eval.json"
fi

# ---- inference speed --------------------------------------------------------------------------
if [ -f "$weights" ] && [ ! -f "$state/policy_throughput.json" ] && [ "$(left)" -gt 60 ]; then
  python3 "$repo/benchmarks/policy_throughput.py" --weights "$weights" --worlds "$SPEED_WORLDS" --dtypes bfloat16 \
    --num-steps 4 2 --n-points 512 256 --iters 5 --out "$state/policy_throughput.json" >> "$state/eval.log" 2>&1 \
    || note "speed: rc $?"
fi
[ -f "$state/policy_throughput.json" ] && cp "$state/policy_throughput.json" "$out/policy_throughput.json"

note "window done after $((SECONDS - t_start)) s"
python3 - "$state/window.jsonl" "$out/window.json" <<'PY'
import json, platform, subprocess, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
try:
    gpu = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                         text=True, timeout=20).stdout.strip()
except Exception:
    gpu = ""
json.dump({"notes": rows, "gpu": gpu or None, "host": platform.node()}, open(sys.argv[2], "w"), indent=1)
PY
tail -5 "$state/eval.log" 2>/dev/null
cat "$out/train_summary.json" 2>/dev/null | head -c 3000
exit 0
