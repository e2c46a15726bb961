#!/usr/bin/env bash
# Issue-5 measurements in one device command, each step bounded so the JSONs written so far
# come back: policy rollouts at the ARS widths, a large fall-through sample at 1 and 2 solver
# iterations (random TGs included), the valid no-contact profile, the largest batch.
#   bash experiments/gpu_issue5.sh        # writes $OUT/*.json and $OUT/*.log
set -u
O=${OUT:-.}
P="python3 -m eetg_jax bench"
step() { local name=$1 lim=$2; shift 2; echo "== $name"; timeout "$lim" "$@" > "$O/$name.log" 2>&1; echo "rc=$? $name"; tail -n 25 "$O/$name.log"; }
step throughput 170 $P --batch-sizes 16384 --policy-batch-sizes 2048,8192,16384 --seconds 1 --repeats 3 --json "$O/bench_widths.json"
step fall_through 150 $P --rollouts none --no-c --fall-through --fall-random --solver-iterations 1,2 --fall-batch 65536 --seconds 1 --repeats 1 --json "$O/fall_65536.json"
step profile 110 python3 experiments/profile_pieces.py --batch 16384 --seconds 1 --pieces physics,nocontact --json "$O/profile_nocontact.json"
step max_batch 130 $P --rollouts none --no-c --batch-sizes 32768 --seconds 0.1 --find-max-batch --json "$O/max_batch.json"
