#!/usr/bin/env bash
# One `aquacap eval` run split into P parts (--part I/P) that run at once as P processes on this
# host, then joined with `aquacap compare --merge`. Each process has its own Python interpreter, so
# the env workers of one part do not wait on another part's GIL; on a GPU host they share the card
# (no preallocation), which only splits its time: on one card, use P=1 and a large --batch
# (BENCHMARKS.md session 7, call 1); P > 1 pays on a many-core CPU host. A part is a normal
# resumable run folder: rerunning this script with the same arguments finishes what is missing,
# and the merge is redone from the parts.
#
#   scripts/eval_parts.sh OUT P [CAP_S] -- EVAL_ARGS...
#   scripts/eval_parts.sh runs/paper2 4 540 -- --suite paper --trials 2 --method full --batch 16
#
# OUT/part-I-of-P/  each part's run folder (trials.jsonl, summary.md, ...), OUT/part-I-of-P.log
# OUT/merged/       the joined run (summary.md/json, trials.jsonl, sr_per_task.png)
# OUT/parts.json    per part: exit code and wall seconds; the whole wall time
# CAP_S (optional) stops every part after that many seconds (SIGINT, then SIGKILL 15 s later);
# trials not finished by then are missing from the merge (rerun to finish them).
set -u
out=${1:?usage: eval_parts.sh OUT P [CAP_S] -- EVAL_ARGS...}
p=${2:?usage: eval_parts.sh OUT P [CAP_S] -- EVAL_ARGS...}
shift 2
cap=0
if [[ ${1:-} != "--" ]]; then cap=$1; shift; fi
[[ ${1:-} == "--" ]] || { echo "eval_parts.sh: put the eval arguments after --" >&2; exit 2; }
shift
[[ $p =~ ^[1-9][0-9]*$ ]] || { echo "eval_parts.sh: P must be a positive integer" >&2; exit 2; }
for a in "$@"; do
  case $a in --out|--out=*|--part|--part=*)
    echo "eval_parts.sh: $a is set by this script" >&2; exit 2 ;;
  esac
done
aq=${AQUACAP:-}
if [[ -z $aq ]]; then
  if [[ -x .venv/bin/aquacap ]]; then aq=.venv/bin/aquacap; else aq="python3 -m aquacap_mjx.cli"; fi
fi
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # P processes share one card
mkdir -p "$out"
t0=$(date +%s.%N)
pids=()
for ((i = 0; i < p; i++)); do
  dir="$out/part-$i-of-$p"
  if ((cap > 0)); then
    timeout -s INT -k 15 "$cap" $aq eval "$@" --part "$i/$p" --out "$dir" --quiet \
      >"$dir.log" 2>&1 &
  else
    $aq eval "$@" --part "$i/$p" --out "$dir" --quiet >"$dir.log" 2>&1 &
  fi
  pids+=($!)
  starts[i]=$(date +%s.%N)
done
rcs=()
walls=()
for ((i = 0; i < p; i++)); do
  wait "${pids[i]}"
  rcs+=($?)
  walls+=("$(python3 -c "import time; print(round(time.time() - ${starts[i]}, 1))")")
done
wall=$(python3 -c "import time; print(round(time.time() - $t0, 1))")
python3 - "$out/parts.json" "$p" "$wall" "${rcs[*]}" "${walls[*]}" <<'EOF'
import json, sys
path, p, wall, rcs, walls = sys.argv[1:]
parts = [{"part": f"{i}/{p}", "rc": int(r), "wall_s": float(w)}
         for i, (r, w) in enumerate(zip(rcs.split(), walls.split()))]
json.dump({"parts": parts, "wall_s": float(wall)}, open(path, "w"), indent=2)
EOF
rm -rf "$out/merged"
dirs=()
for ((i = 0; i < p; i++)); do dirs+=("$out/part-$i-of-$p"); done
$aq compare --merge "$out/merged" "${dirs[@]}"
echo "eval_parts.sh: parts' exit codes ${rcs[*]}; wall ${wall} s; merged run in $out/merged"
for r in "${rcs[@]}"; do [[ $r == 0 ]] || exit 1; done
