#!/usr/bin/env bash
# One device command for issue 29's episode parity TG by TG: MJX at the training solver
# (10/20 since issue 29), its converged self and cheaper settings (30/30, 3/6, 6/12) on the
# GPU, MuJoCo C at 10/20 on all 63 TGs on the machine's cores beside it, and, with
# BEFORE=<tree> (a copy of src/ and models/ holding the collider before the box-by-box one),
# MJX's old collider at 3/6 and 30/30; then the MJX throughput at 10/20 and 3/6 at 16,384
# worlds. Writes $OUT/*.json and logs; compare here with `python experiments/contact_fidelity.py --compare c.json mjx.json`.
#   END=$(( $(date +%s) + 540 )) BEFORE=.alt/before bash experiments/gpu_parity.sh
set -u
O=${OUT:-.}
END=${END:-0}
TAIL=8
source "$(dirname "$0")/gpu_step.sh"
P="python3 experiments/contact_fidelity.py --parity"
cpid=
if [ "$END" -gt 0 ]; then
  (timeout $(( END - $(date +%s) - 20 )) $P --backends c --solver 10/20 --threads 12 --tgs-from results/contact_parity/c_30x30.json \
    --json "$O/c.json" > "$O/c.log" 2>&1; echo "rc=$? c (background)") &
  cpid=$!
fi
step mjx 240 $P --backends mjx --solver 10/20,30/30,3/6,6/12 --tgs-from results/contact_parity/c_30x30.json --json "$O/mjx.json"
if [ -n "${BEFORE:-}" ]; then
  step mjx_before 150 env PYTHONPATH="$PWD/$BEFORE/src:${PYTHONPATH:-}" $P --backends mjx --tgs-from results/contact_parity/c_30x30.json \
    --solver 3/6,30/30 --json "$O/mjx_before.json"
fi
# The training solver's cost: 10/20 (the default) and 3/6, open loop and policy, 16,384 worlds.
step bench 100 python3 -m eetg_jax bench --backends mjx --no-c --rollouts tg,policy \
  --batch-sizes 16384 --seconds 1 --repeats 3 --json "$O/bench_10x20.json"
step bench_3x6 80 python3 -m eetg_jax bench --backends mjx --no-c --rollouts tg,policy \
  --batch-sizes 16384 --seconds 1 --repeats 3 --set solver_iterations=3 --set ls_iterations=6 \
  --json "$O/bench_3x6.json"
[ -n "$cpid" ] && wait "$cpid"
tail -n 4 "$O/c.log" 2>/dev/null
