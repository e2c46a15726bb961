#!/usr/bin/env bash
# One device command for both open GPU items when only one call can be had: Table I for all
# seven algorithms at SCALE (bounded by TABLE_MINUTES), then the issue-5 measurements that fit
# before the command's END. Files back: $OUT/runs_<tag>.tgz (gpu_table1.sh), $OUT/issue5.tgz.
#   SCALE=0.004 ME_BATCH=128 TABLE_MINUTES=6 bash experiments/gpu_table1_and_issue5.sh
set -u
T0=$(date +%s)
SCALE=${SCALE:-0.004} ME_BATCH=${ME_BATCH:-128} MINUTES=${TABLE_MINUTES:-6} bash experiments/gpu_table1.sh
echo "table rc=$? after $(( $(date +%s) - T0 )) s"
mkdir -p "$OUT/i5"
OUT="$OUT/i5" TAR="$OUT/issue5.tgz" END=$(( T0 + ${TOTAL:-560} )) bash experiments/gpu_issue5.sh
rm -rf "$OUT/i5"  # all of it is in issue5.tgz (fewer files to fetch)
