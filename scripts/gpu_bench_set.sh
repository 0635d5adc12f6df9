#!/usr/bin/env bash
# Runs a set of GPU benchmarks in one device call, each under its own wall-clock cap, and packs what
# they wrote into $OUT (the device tool brings back at most 8 files, 2 folders down: so each step's
# log and JSON go to $OUT/<step>.log / .json and bulky folders are packed into $OUT/<step>.tgz).
#
#   source scripts/gpu_env.sh; scripts/gpu_bench_set.sh "$OUT" ppo_goto:330 render:80 whole:90
#
# Each argument is STEP[:SECONDS] (SECONDS = cap for that step, default 120). A step that fails or
# runs past its cap is reported and the next one still runs. Steps:
#   ppo_goto, ppo_pick   train + evaluate PPO (scripts/train_ppo.py), checkpoint packed as .tgz
#   expert               expert calibration, 5 trials x 20 tasks (scripts/expert_calibration.py)
#   render               camera frames/s vs batch (scripts/bench_render.py)
#   whole                render + perception frames/s vs batch (scripts/bench_perception.py --whole)
#   icp                  ICP clouds/s vs batch (scripts/bench_perception.py)
#   eval                 evaluation wall time and time shares (scripts/bench_eval.py);
#                        BENCH_BATCHES, BENCH_TPC, BENCH_BUDGET_S, and BENCH_ARGS (more
#                        bench_eval.py arguments, e.g. "--trials 16 --sample-stacks")
#   agent, agent_nomem, agent_vlm, agent_single, agent_open
#                        the paper suite, AGENT_TRIALS (default 2) trials per task, with the full /
#                        no-memory / vlm-perception / single-agent / open-loop agent on the heuristic
#                        backend, in AGENT_PROCS (default 1) processes (scripts/eval_parts.sh;
#                        on one card, more processes only share its time: BENCHMARKS.md
#                        session 7, call 1), AGENT_BATCH (default 96) envs per scene family;
#                        AGENT_TASKS (comma-separated) narrows the tasks; AGENT_TPC: ticks per call
#   eval_shard           eval, each batch placed over every local device (bench_eval --shard)
#   physics              physics env-steps/s vs batch (scripts/bench_physics.py); PHYS_BATCHES
#   physics_shard        physics, the env axis over every local device (bench_physics --shard)
set -u
out=${1:?usage: gpu_bench_set.sh OUT STEP[:SECONDS] ...}
shift
work=/tmp/gpu_bench_set
mkdir -p "$out" "$work"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader >"$out/device.txt" 2>&1
python3 -c 'import jax; print(jax.__version__, jax.devices())' >>"$out/device.txt" 2>&1

ppo_args=(--num-timesteps 100000000 --num-minibatches 16 --unroll-length 10 --learning-rate 5e-4
  --entropy-cost 5e-3 --save-every 5 --eval-trials 40)

run_step() {
  local step=$1 cap=$2 train_s shard=
  [[ $step == *_shard ]] && shard=--shard
  # PPO: leave the evaluation about 90 s of the cap.
  train_s=$((cap > 180 ? cap - 90 : cap / 2))
  case $step in
    ppo_goto)
      python3 scripts/train_ppo.py --task goto_charge_station --out "$work/ppo_goto" \
        --num-envs 4096 --batch-size 1024 --max-wall-s "$train_s" "${ppo_args[@]}" ;;
    ppo_pick)
      python3 scripts/train_ppo.py --task pick_red_shallow --out "$work/ppo_pick" \
        --num-envs 2048 --batch-size 512 --max-wall-s "$train_s" --eval-max-s 60 "${ppo_args[@]}" ;;
    expert)
      python3 scripts/expert_calibration.py --trials 5 --gpus 1 --tick 0.2 --out "$work/expert" ;;
    render)
      python3 scripts/bench_render.py --batches 1,16,64,256,1024 --chunk 256 \
        --budget-s $((cap - 30)) --out "$out/render.json" ;;
    whole)
      python3 scripts/bench_perception.py --whole --batches 1,32,256 --reps 3 \
        --out "$out/whole.json" ;;
    icp)
      python3 scripts/bench_perception.py --batches 1,16,64,256,1024,4096 --no-open3d \
        --out "$out/icp.json" ;;
    eval|eval_shard)
      python3 scripts/bench_eval.py --batches "${BENCH_BATCHES:-48}" \
        --ticks-per-call "${BENCH_TPC:-1}" --budget-s "${BENCH_BUDGET_S:-$((cap - 60))}" \
        ${BENCH_ARGS:-} $shard --out "$out/$step.json" ;;
    agent|agent_nomem|agent_vlm|agent_single|agent_open)
      local m=${step#agent}
      case $m in ""|_) m=full ;; _nomem) m=no-memory ;; _vlm) m=vlm-perception ;;
        _single) m=single-agent ;; _open) m=open-loop ;; esac
      AQUACAP="python3 -m aquacap_mjx.cli" scripts/eval_parts.sh "$work/$step" \
        "${AGENT_PROCS:-1}" $((cap - 40)) -- --suite paper --trials "${AGENT_TRIALS:-2}" \
        ${AGENT_TASKS:+--tasks "$AGENT_TASKS"} --method "$m" --backend heuristic \
        --batch "${AGENT_BATCH:-96}" --ticks-per-call "${AGENT_TPC:-1}"
      cp "$work/$step/merged/summary.md" "$out/$step.summary.md" 2>/dev/null
      cp "$work/$step/merged/trials.jsonl" "$out/$step.trials.jsonl" 2>/dev/null ;;
    physics|physics_shard)
      python3 scripts/bench_physics.py --scenes open_water,grasp --hydro on \
        --batches "${PHYS_BATCHES:-1,1024,8192}" --steps 50 --reps 3 $shard \
        --out "$out/$step.json" ;;
    *) echo "unknown step $step"; return 2 ;;
  esac
}

for arg in "$@"; do
  step=${arg%%:*}
  cap=${arg#*:}
  [[ $cap == "$arg" ]] && cap=120
  echo "== $step (cap ${cap}s) $(date -u +%H:%M:%S)"
  t0=$SECONDS
  # timeout -s INT first, so Python's finally blocks (checkpoints, JSON) run; KILL 15 s later.
  timeout -s INT -k 15 "$cap" bash -c "$(declare -f run_step); ppo_args=(${ppo_args[*]}); \
    work=$work; out=$out; run_step $step $cap" >"$out/$step.log" 2>&1
  rc=$?
  echo "== $step rc=$rc in $((SECONDS - t0))s"
  tail -n 25 "$out/$step.log"
  if [[ -d $work/$step ]]; then
    tar czf "$out/$step.tgz" -C "$work" "$step" 2>/dev/null
  fi
done
