#!/usr/bin/env bash
# The device command of 2026-12-17 (commit 97ddf9d: issue 21's column contact + ramp): the
# throughput of the corrected contact, the fall-through check on 65,536 robots at 1 and 2
# solver iterations, and the contact-fidelity numbers that are slow on a 2-core CPU (the
# 80-cell MJX-vs-C medians at the paper's 20 replications; the MJX paired worlds).
#   END=$(( $(date +%s) + 540 )) bash experiments/gpu_contact_bench_fidelity.sh     # writes $OUT/*
set -u
O=${OUT:-.}
END=${END:-0}
P="python3 -m eetg_jax bench"
TAIL=30
source "$(dirname "$0")/gpu_step.sh"
step bench 130 $P --backends mjx --no-c --batch-sizes 4096,16384 --policy-batch-sizes 8192,16384 --seconds 1 --repeats 3 --json "$O/bench_gpu.json"
step fall_through 150 $P --rollouts none --no-c --fall-through --fall-random --fall-batch 65536 --solver-iterations 1,2,4 --seconds 1 --repeats 1 --json "$O/fall_65536.json"
step cells 100 python3 experiments/contact_fidelity.py --no-pairs --cells 20 --json "$O/fidelity_cells.json"
step pairs_mjx 300 python3 experiments/contact_fidelity.py --backends mjx --solvers training --json "$O/fidelity_mjx.json"
