#!/usr/bin/env bash
# Advance one long run by one device command (GPU leases are short). Starts the run
# under results/ (or continues it with --resume when its checkpoints are there), stops cleanly at
# the last chunk boundary before MINUTES, and tars the whole run directory, checkpoints included,
# to $OUT/<name>.tgz. Locally afterwards: tar xzf <name>.tgz -C results && git add results/<name>.
#   RUN=results/eetg-paper-s0 MINUTES=8 bash experiments/gpu_long.sh eetg --config paper --seed 0
set -u
RUN=${RUN:?set RUN=results/<name>}
MINUTES=${MINUTES:-8}
O=${OUT:-.}
name=$(basename "$RUN")
resume=()
[ -d "$RUN/checkpoints" ] && resume=(--resume)
# The log goes beside the run until the command made the directory (a fresh run refuses an
# existing --run-dir), then is appended to RUN/log.txt.
log=$(mktemp)
echo "== $(date -u +%FT%TZ) $* --run-dir $RUN --max-minutes $MINUTES ${resume[*]}" >> "$log"
# the machine of this piece: host CPU and card (a piece may land on another kind of machine)
cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
card=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1)
echo "== machine: ${cpu:-unknown CPU}, $(nproc) cores; ${card:-no GPU}" >> "$log"
python3 -m eetg_jax "$@" --run-dir "$RUN" --max-minutes "$MINUTES" --no-progress "${resume[@]}" 2>&1 \
  | grep -v -i "import warp" | tee -a "$log"
rc=${PIPESTATUS[0]}
mkdir -p "$RUN" && cat "$log" >> "$RUN/log.txt"
tar czf "$O/$name.tgz" -C "$(dirname "$RUN")" "$name"
exit "$rc"
