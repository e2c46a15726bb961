#!/usr/bin/env bash
# One device command for issue 29's episode parity TG by TG: MJX at the training solver and
# the settings that may converge (3/6, 30/30, 10/20, 6/12) on the GPU, MuJoCo C at 3/6 and
# 30/30 on the machine's cores beside it, and, with BEFORE=<tree> (a copy of src/ and
# models/ holding the collider before the box-by-box one), MJX's old collider at 3/6 and
# 30/30; then the policy-rollout throughput at 16,384 worlds. Writes $OUT/*.json and logs;
# compare here with `python experiments/contact_fidelity.py --compare c.json mjx.json`.
#   END=$(( $(date +%s) + 540 )) BEFORE=.alt/before bash experiments/gpu_parity.sh
set -u
O=${OUT:-.}
END=${END:-0}
TAIL=8
source "$(dirname "$0")/gpu_step.sh"
P="python3 experiments/contact_fidelity.py --parity"
cpid=
if [ "$END" -gt 0 ]; then
  (timeout $(( END - $(date +%s) - 20 )) $P --backends c --solver 3/6,30/30 --threads 12 \
    --json "$O/c.json" > "$O/c.log" 2>&1; echo "rc=$? c (background)") &
  cpid=$!
fi
step mjx 240 $P --backends mjx --solver 3/6,30/30,10/20,6/12 --json "$O/mjx.json"
if [ -n "${BEFORE:-}" ]; then
  step mjx_before 150 env PYTHONPATH="$PWD/$BEFORE/src:${PYTHONPATH:-}" $P --backends mjx \
    --solver 3/6,30/30 --json "$O/mjx_before.json"
fi
step bench 100 python3 -m eetg_jax bench --backends mjx --no-c --rollouts policy \
  --batch-sizes 16384 --seconds 1 --repeats 3 --json "$O/bench_policy.json"
[ -n "$cpid" ] && wait "$cpid"
tail -n 4 "$O/c.log" 2>/dev/null
