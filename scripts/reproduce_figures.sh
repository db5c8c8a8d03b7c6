#!/usr/bin/env bash
# From nothing to every figure and Table 1:  bash scripts/reproduce_figures.sh [small|paper]
# data -> five networks -> in-the-loop evaluations -> docs/figures/. Steps already done
# (datasets, trained runs) are skipped, so an interrupted run resumes. The five networks are
# the paper's recipe on the preset's data (the comparisons of its figures: L_p against
# L_p + L_d, beta1* against beta2*, linear against ReLU); every evaluation also runs the
# shipped network (SHIPPED, the solver spec: nn = src/neuroflip/assets/nn_default.ckpt, issue
# 13's `local`) as `shipped`, and Figs. 6-7 run again at R80 (the paper's 80^3; 0 skips it).
# Another simulator system, end to end (its own data, networks, runs and figures):
#   TAG=_vc_off SIM="sim.volume_correction=false sim.jitter=1.0" FIGS=docs/figures/vc_off \
#     bash scripts/reproduce_figures.sh small
set -euo pipefail
cd "$(dirname "$0")/.."
PRESET=${1:-small}
EPOCHS=${EPOCHS:-8}
TAG=${TAG:-}
SIM=${SIM:-}   # sim.* overrides for every simulation (data, evaluations, Table 1)
FIGS=${FIGS:-docs/figures}
SHIPPED=${SHIPPED:-nn}
R80=${R80:-80}
OUT=outputs/reproduce/$PRESET$TAG
BIN=.venv/bin
R=$($BIN/python -c "import yaml;print(yaml.safe_load(open('conf/preset/$PRESET.yaml'))['resolution'])")
T0=$(date +%s)
step() { echo "[$(( $(date +%s) - T0 ))s] $*"; }

step "data: preset=$PRESET"
$BIN/neuroflip-generate preset=$PRESET progress=false hydra.run.dir=$OUT/generate \
  "output=data/${PRESET}${TAG}_shard0.h5" $SIM
DATA="data.path=data/${PRESET}${TAG}_shard*.h5"

train() {  # name, overrides...
  local name=$1; shift
  if [ ! -f $OUT/train/$name/metrics.json ]; then
    step "train $name: $*"
    $BIN/neuroflip-train "$DATA" trainer.max_epochs=$EPOCHS trainer.enable_progress_bar=false \
      hydra.run.dir=$OUT/train/$name "$@" > $OUT/train_$name.log 2>&1
  fi
}
mkdir -p $OUT
train beta2_w1_relu features=beta2 loss.w=1 model.activation=relu
train beta2_w0_relu features=beta2 loss.w=0 model.activation=relu
train beta1_w1_relu features=beta1 loss.w=1 model.activation=relu
train beta2_w1_linear features=beta2 loss.w=1 model.activation=linear
train beta_w1_relu features=beta loss.w=1 model.activation=relu  # for scripts/pareto_figures.sh
ck() { echo "$OUT/train/$1/checkpoints/last.ckpt"; }
S="shipped:$SHIPPED"

evaluate() {  # name, overrides...
  local name=$1; shift
  step "evaluate $name: $*"
  $BIN/neuroflip-evaluate progress=false hydra.run.dir=$OUT/eval/$name $SIM "$@" > $OUT/eval_$name.log 2>&1
}
evaluate fig5 scene=ball_hits_surface resolution=$R frames=80 'render_frames=[20,40,60,80]' \
  "solvers=[pcg,Lp_plus_Ld:$(ck beta2_w1_relu),Lp_only:$(ck beta2_w0_relu),$S]"
evaluate fig6_7 scene=dam_obstacles resolution=$R frames=200 \
  "solvers=[pcg,beta1:$(ck beta1_w1_relu),beta2:$(ck beta2_w1_relu),$S]"
if [ "$R80" -gt 0 ]; then
  evaluate fig6_7_r$R80 scene=dam_obstacles resolution=$R80 frames=200 \
    "solvers=[pcg,beta1:$(ck beta1_w1_relu),beta2:$(ck beta2_w1_relu),$S]"
fi
evaluate fig13 scene=reciprocating_tank resolution=$R frames=300 \
  "solvers=[pcg,beta2:$(ck beta2_w1_relu),$S]"
for s in two_balls dam_break pour_steps; do
  evaluate fig14_$s scene=$s resolution=$R frames=150 "solvers=[pcg,beta2:$(ck beta2_w1_relu),$S]"
done
evaluate linear_relu scene=two_balls resolution=$R frames=90 'render_frames=[30,60,90]' \
  "solvers=[pcg,relu:$(ck beta2_w1_relu),linear:$(ck beta2_w1_linear),$S]"
for k in 1 2 3; do
  evaluate scale_finer_$k scene=dam_obstacles resolution=$(( R * k )) frames=80 \
    "solvers=[pcg,beta2:$(ck beta2_w1_relu),$S]"
  if [ "$k" -gt 1 ]; then
    evaluate scale_fixed_dx_$k scene=dam_obstacles scale=$k resolution=$(( R * k )) frames=80 \
      "solvers=[pcg,beta2:$(ck beta2_w1_relu),$S]"
  fi
done
step "table 1"
$BIN/neuroflip-bench task=table1 "nn.warmup_frames=8" hydra.run.dir=$OUT/table1 $SIM > $OUT/table1.log 2>&1
step "NN against cold PCG"
$BIN/neuroflip-bench task=nn_speed "nn_speed.network=$SHIPPED" \
  hydra.run.dir=$OUT/nn_speed $SIM > $OUT/nn_speed.log 2>&1
step "figures -> docs/figures"
mkdir -p $FIGS
$BIN/python scripts/make_figures.py $OUT $FIGS
step "done"
