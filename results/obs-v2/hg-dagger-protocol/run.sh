#!/bin/bash
# HG-DAgger protocol separation: which of the paper's warm-up, its loss (log-likelihood) and sampling costs HG-DAgger its success on v2
cd "$(dirname "$0")/../../.."  # the repository root
export SDL_VIDEODRIVER=offscreen JAX_PLATFORMS=cpu
ROOT=results/obs-v2/hg-dagger-protocol/runs
WARM="--hg_dagger.warmup_demos runs/demos/expert_36k_v2.npz --hg_dagger.warmup_rows 30000 --run.total_steps 20000"
run() { # name seed flags...
  name=$1; seed=$2; shift 2
  [ -f $ROOT/$name-s$seed/summary.json ] && return
  .venv/bin/python -m haco_jax.cli train --method "${METHOD:-hg-dagger}" --run.name $name-s$seed --run.run_root $ROOT --run.seed $seed --run.final_eval_episodes 50 --run.progress false "$@" > $ROOT/$name-s$seed.log 2>&1
}
mkdir -p $ROOT
lane() {
  for seed in 0 1 2; do
    case $1 in
      a) run warmup-mle-mode $seed $WARM --hg_dagger.training_action mode ;;
      b) run warmup-mse $seed $WARM --hg_dagger.loss mse ;;
      c) run warmup-mse-mode $seed $WARM --hg_dagger.loss mse --hg_dagger.training_action mode ;;
      d) run scratch-mle $seed --run.total_steps 30000 ;;
      e) METHOD=iwr run iwr-warmup-mse-mode $seed --iwr.warmup_demos runs/demos/expert_36k_v2.npz \
           --iwr.warmup_rows 30000 --run.total_steps 20000 --iwr.loss mse --iwr.training_action mode ;;
    esac
  done
}
(lane a; lane c) &
(lane b; lane d) &
wait
lane e
wait
