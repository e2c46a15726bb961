# Sourced by the gpu_*.sh device scripts: `step NAME LIMIT CMD...` runs CMD under `timeout`,
# bounded by what is left before END (epoch s; 0 = no bound), logs to $O/NAME.log and
# prints its tail (TAIL lines, default 16). TAR: re-tar $O after every step, so a command
# cut short still returns what ran. SKIP: comma-separated step names not to run (a short
# lease runs the rest).
step() {
  local name=$1 lim=$2; shift 2
  case ",${SKIP:-}," in *",$name,"*) echo "== $name skipped (SKIP)"; return;; esac
  if [ "${END:-0}" -gt 0 ]; then
    local left=$(( END - $(date +%s) ))
    [ "$left" -lt 45 ] && { echo "== $name skipped: ${left} s left"; return; }
    [ "$left" -lt "$lim" ] && lim=$left
  fi
  echo "== $name (limit $lim s)"; timeout "$lim" "$@" > "$O/$name.log" 2>&1
  echo "rc=$? $name"; grep -v -i warp "$O/$name.log" | tail -n "${TAIL:-16}"
  if [ -n "${TAR:-}" ]; then tar czf "$TAR" -C "$(dirname "$O")" "$(basename "$O")"; fi
}
