#!/usr/bin/env bash
# Fetch cells under one change to the first Fetch apparatus (sbx, train_freq = gradient_steps = 16);
# each variant has its own run directories, runs/VARIANT/fetch-pick-place/METHOD-sSEED.
# Usage: bash benchmarks/fetch_variant.sh VARIANT PLACEMENT:SEED:STEPS...
#   e.g. bash benchmarks/fetch_variant.sh deep-utd2-ln-ebp-rank se_targets:0:60000
# Results: deep-utd2-ln-ebp-rank is the apparatus of the tables: its result files go to
#   benchmarks/results/fetch-pick-place/METHOD-sSEED, read by precondrl table fetch-pick-place. Every other variant
#   writes to runs/VARIANT/results/fetch-pick-place (precondrl table fetch-pick-place --results runs/VARIANT/results);
#   $RESULTS overrides either. Variants:
#   hover           --env-set hover=0.04: the reach leg aims 4 cm above the cube until within 2 cm
#                   of it in xy, then at the cube
#   random-eps      --set random_eps=0.3: 30 % of env steps take a uniform action (BN-free, every row)
#   ema             --set policy_ema=0.995: evaluate a Polyak average of the actor; training is the
#                   main cells' exactly, the live actor's success is logged as success_eval_raw
#   ema-random-eps  both of the last two; training is random-eps's exactly
#   ema-random-eps-ln  ema-random-eps plus --set critic_layer_norm=true: LayerNorm in the critics
#                   (sbx's DroQ option) against the early Q divergence that sank se_targets s0 under random-eps
#   ez-ln           ema-random-eps-ln with the random actions held: random_eps=0.1 random_hold=8 (a uniform
#                   action held 1-8 steps; about a third of the steps random, as at random_eps=0.3)
#   utd2-ln, utd4-ln  ema-random-eps-ln with 2 or 4 gradient steps per env step (gradient_steps=32 or 64
#                   every 16 env steps; the LayerNorm critics keep a higher update-to-data ratio stable)
#   deep-utd2-ln    utd2-ln with three hidden layers, net_arch=[256,256,256] (HER baselines' depth)
#   deep-utd2-ln-wide  deep-utd2-ln with the grasp zone twice as large (--env-set tau_reach=0.04
#                   tau_below=0.03 tau_above=0.02), the zone under which SV kept the deep baselines' success
#   deep-utd2-ln-ebp  deep-utd2-ln with energy-based prioritisation of the replay (--set her_priority=energy:
#                   episodes replayed in proportion to the cube's trajectory energy, EBP, Zhao & Tresp 2018)
#   deep-utd2-ln-ebp-rank  the same, episodes replayed by the rank of their energy (her_priority=energy_rank):
#                   the apparatus of the tables
#   tqc-deep-utd2-ln  deep-utd2-ln on TQC (truncated quantile critics, 25 quantiles x 2 critics, top 2 per
#                   critic dropped; the zoo's Fetch algorithm) instead of SAC
#   sb3-ln          ema-random-eps-ln on SB3's torch SAC with its default schedule (train_freq =
#                   gradient_steps = 1): the throughput row's sample-efficiency check against sbx 16/16
# $EXTRA_SET adds --set keys that do not change training, e.g. EXTRA_SET=checkpoint_every=10000
# (a checkpoint every 10k steps instead of 20k, for a cell that must be snapshotted before its machine goes away);
# on a resume too, where it is saved into the run's config.json.
set -euo pipefail
variant=${1:?usage: fetch_variant.sh VARIANT PLACEMENT:SEED:STEPS...}; shift
envset=""  # domain options (--env-set) go last, after every --set key
ln="random_eps=0.3 policy_ema=0.995 critic_layer_norm=true"  # ema-random-eps-ln, the base of the later variants (later --set keys win)
case $variant in
  hover) extra="" envset="--env-set hover=0.04" ;;
  random-eps) extra="random_eps=0.3" ;;
  ema) extra="policy_ema=0.995" ;;
  ema-random-eps) extra="random_eps=0.3 policy_ema=0.995" ;;
  ema-random-eps-ln) extra=$ln ;;
  ez-ln) extra="$ln random_eps=0.1 random_hold=8" ;;
  utd2-ln) extra="$ln gradient_steps=32" ;;
  utd4-ln) extra="$ln gradient_steps=64" ;;
  deep-utd2-ln) extra="$ln gradient_steps=32 net_arch=[256,256,256]" ;;
  deep-utd2-ln-wide) extra="$ln gradient_steps=32 net_arch=[256,256,256]"
    envset="--env-set tau_reach=0.04 tau_below=0.03 tau_above=0.02" ;;
  deep-utd2-ln-ebp) extra="$ln gradient_steps=32 net_arch=[256,256,256] her_priority=energy" ;;
  deep-utd2-ln-ebp-rank) extra="$ln gradient_steps=32 net_arch=[256,256,256] her_priority=energy_rank" ;;
  tqc-deep-utd2-ln) extra="$ln gradient_steps=32 net_arch=[256,256,256] algo=tqc" ;;
  sb3-ln) extra="$ln backend=sb3 train_freq=1 gradient_steps=1" ;;
  *) echo "unknown variant '$variant': use hover, random-eps, ema, ema-random-eps, ema-random-eps-ln, ez-ln, utd2-ln, utd4-ln, deep-utd2-ln, deep-utd2-ln-wide, deep-utd2-ln-ebp, deep-utd2-ln-ebp-rank, tqc-deep-utd2-ln or sb3-ln" >&2; exit 2 ;;
esac
results=runs/$variant/results
if [ "$variant" = deep-utd2-ln-ebp-rank ]; then results=benchmarks/results; fi
RUNS=runs/$variant RESULTS=${RESULTS:-$results} \
  TRAIN_ARGS="--set backend=sbx train_freq=16 gradient_steps=16 $extra ${EXTRA_SET:-} $envset" \
  RESUME_ARGS="${EXTRA_SET:+--set $EXTRA_SET}" \
  exec bash "$(dirname "$0")/cells.sh" fetch-pick-place "$@"
