#!/usr/bin/env bash
# benchmarks/gpu_check.sh — the check of deep.train's GPU path (issue 14), one short script.
#
#   benchmarks/gpu_check.sh [--device cuda|cuda:N|cpu] [--episodes N] [--num-envs K] [--out DIR]
#
# For ARE-AC on halfcheetah_2x3 and simple_spread (noise mid, seed 111, the paper preset, one torch thread, K = 64
# environment copies: vectorised rollouts, `are-ref train --num-envs 64`), it trains the same fixed-seed run twice
# with `are-ref train`: once with --device cpu (the reference) and once with --device DEVICE (default cuda), then
# prints, per environment,
#   - steps/s of each run (environment steps over the wall time of the whole `are-ref train` command, start-up
#     included) and their ratio DEVICE / cpu;
#   - whether their metrics agree: every metric finite in both runs, and the final evaluation's Table 1 metric
#     (eval/table1 over 10 episodes) within the stated tolerance  |a − b| ≤ 3·√(s_a² + s_b²)/√10  (s: its std over
#     the evaluation episodes, eval/table1_std), i.e. the two evaluations are statistically indistinguishable;
#     and, for information, the largest relative difference of the losses of the first update round (CPU and
#     CUDA kernels round differently and the CUDA generator draws other numbers, so bit equality is not expected;
#     with --device cpu the two runs are identical and the difference is 0).
# Exit code 0 when both environments agree, 1 when one does not, 2 on bad arguments.
#
# Budget: the default 128 episodes (two rounds of the 64 copies, 6 400 environment steps, update rounds from step
# 256 on, one per 50 environment steps as with K = 1) take about 20-30 s of CPU per run on one core, so the four
# runs take about 2 minutes.
#
# K = 64: the copies are stepped together and every network is evaluated once per step on the 64 observations
# (deep.envs.vector, TrainConfig.num_envs), which is what a GPU needs: at K = 1 its batch-1 calls would cost more
# than a CPU core's. The update rounds (batch 1024, Table 2) are the same for every K. `--num-envs 1` measures
# the unvectorised loop instead.
#
# Status: written without a GPU; it has NOT been run on a GPU yet (docs/deep.md). `--device cpu` is the dry run
# that checks the script itself on any machine (both runs on the CPU: they must agree exactly).
set -euo pipefail

DEVICE=cuda
EPISODES=128
NUM_ENVS=64
OUT=""
usage() { sed -n '2,4p' "$0" | sed 's/^# \{0,1\}//'; }
while [[ $# -gt 0 ]]; do
  case "$1" in
    --device) DEVICE="${2:?--device needs a value}"; shift 2 ;;
    --episodes) EPISODES="${2:?--episodes needs a value}"; shift 2 ;;
    --num-envs) NUM_ENVS="${2:?--num-envs needs a value}"; shift 2 ;;
    --out) OUT="${2:?--out needs a value}"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "gpu_check.sh: error: unknown argument $1" >&2; usage >&2; exit 2 ;;
  esac
done
if ! [[ "$EPISODES" =~ ^[1-9][0-9]*$ ]]; then echo "gpu_check.sh: error: --episodes must be a positive integer" >&2; exit 2; fi
if ! [[ "$NUM_ENVS" =~ ^[1-9][0-9]*$ ]]; then echo "gpu_check.sh: error: --num-envs must be a positive integer" >&2; exit 2; fi
if ! [[ "$DEVICE" =~ ^(cpu|cuda(:[0-9]+)?)$ ]]; then echo "gpu_check.sh: error: --device must be cpu, cuda or cuda:N" >&2; exit 2; fi

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-$ROOT/.venv/bin/python}"
[[ -x "$PY" ]] || PY="$(command -v python3)"
OUT="${OUT:-$(mktemp -d "${TMPDIR:-/tmp}/gpu_check.XXXXXX")}"
mkdir -p "$OUT"
export OMP_NUM_THREADS=1

echo "gpu_check: ARE-AC, noise mid, seed 111, $EPISODES episodes, K = $NUM_ENVS environment copies; cpu vs $DEVICE; runs in $OUT"
"$PY" -c 'import torch, sys; d = sys.argv[1]; print("torch", torch.__version__, "| cuda available:", torch.cuda.is_available(), "|", torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU")' "$DEVICE"
if [[ "$DEVICE" == cuda* ]] && ! "$PY" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)'; then
  echo "gpu_check.sh: error: --device $DEVICE but torch sees no CUDA device (use --device cpu for the dry run)" >&2
  exit 2
fi

for env in halfcheetah_2x3 simple_spread; do
  for role in reference check; do
    dev=cpu; [[ "$role" == check ]] && dev="$DEVICE"
    dir="$OUT/$env-$role-${dev//:/}"
    rm -rf "$dir"
    t0=$(date +%s.%N)
    (cd "$OUT" && "$PY" -m are_ref.cli train --env "$env" --algo are_ac --noise mid --seed 111 --episodes "$EPISODES" \
      --eval-every 0 --eval-episodes 10 --checkpoint-every "$EPISODES" --config learning_starts=256 \
      --num-envs "$NUM_ENVS" --device "$dev" --threads 1 --no-tensorboard --no-progress --out "$dir" > "$dir.log" 2>&1) \
      || { echo "gpu_check.sh: are-ref train failed on $env ($dev); see $dir.log" >&2; tail -5 "$dir.log" >&2; exit 1; }
    t1=$(date +%s.%N)
    "$PY" -c 'import sys; print(float(sys.argv[2]) - float(sys.argv[1]))' "$t0" "$t1" > "$dir/wall_s"
  done
done

"$PY" - "$OUT" "$DEVICE" "$NUM_ENVS" <<'PYEOF'
import csv, json, math, sys
from pathlib import Path

out, device, num_envs = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
Z = 3.0  # the stated tolerance: 3 standard errors of the difference of the two evaluations
ok_all = True
print(f"\n| env | cpu steps/s | {device} steps/s | {device} / cpu | eval/table1 cpu | eval/table1 {device} | "
      "tolerance | first-round losses, max rel. diff | agree |")
print("|---|---:|---:|---:|---:|---:|---:|---:|:---:|")
for env in ("halfcheetah_2x3", "simple_spread"):
    runs = []
    for role, dev in (("reference", "cpu"), ("check", device)):
        d = out / f"{env}-{role}-{dev.replace(':', '')}"
        result = json.loads((d / "result.json").read_text())
        with (d / "metrics.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        runs.append((result, rows, float((d / "wall_s").read_text())))
    (ra, rows_a, wa), (rb, rows_b, wb) = runs
    sps_a, sps_b = ra["steps"] / wa, rb["steps"] / wb
    fa, fb = ra["final_eval"], rb["final_eval"]
    values = [float(v) for rows in (rows_a, rows_b) for r in rows for v in r.values() if v not in ("", None)]
    finite = all(math.isfinite(v) for v in values) and all(math.isfinite(v) for f in (fa, fb) for v in f.values())
    a, b = fa["eval/table1"], fb["eval/table1"]
    tol = Z * math.sqrt(fa["eval/table1_std"] ** 2 + fb["eval/table1_std"] ** 2) / math.sqrt(10)
    first = lambda rows: next((r for r in rows if r.get("losses/critic_0")), {})  # noqa: E731
    la, lb = first(rows_a), first(rows_b)
    keys = [k for k in la if k.startswith("losses/") and la[k] and lb.get(k)]
    rel = max((abs(float(la[k]) - float(lb[k])) / max(abs(float(la[k])), 1e-12) for k in keys), default=float("nan"))
    agree = finite and ra["status"] == rb["status"] == "finished" and abs(a - b) <= tol
    ok_all &= agree
    print(f"| {env} | {sps_a:.0f} | {sps_b:.0f} | {sps_b / sps_a:.2f} | {a:.4f} | {b:.4f} | ±{tol:.4f} | {rel:.2e} | "
          f"{'yes' if agree else 'NO'} |")
print("\nsteps/s: environment steps (training and evaluation) over the wall time of the whole `are-ref train` "
      f"command, start-up and the final K = 1 evaluation included; K = {num_envs} environment copies in training.")
print("agree: all metrics finite, both runs finished, |Δ eval/table1| ≤ 3·√(s_cpu² + s_dev²)/√10.")
sys.exit(0 if ok_all else 1)
PYEOF
