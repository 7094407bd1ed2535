#!/usr/bin/env bash
# Regenerates results/ from the shipped checkpoints (src/woi/checkpoints/cpu_*.pt: the WoI policy and
# the baselines/ablations trained so far): the paper's scenario suite (Table 2/3-style tables in
# Markdown/CSV/JSON with the paper's numbers beside ours, Fig. 3–5-style plots) and the training curve.
#   EPISODES=1000 bash scripts/make_results.sh      # the paper's 1000 episodes (default 100)
#   EPISODES=1000 OUT=results/episodes_1000 CKPTS=src/woi/checkpoints/cpu_woi.pt bash scripts/make_results.sh
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-100}
CKPTS=${CKPTS:-$(ls src/woi/checkpoints/cpu_*.pt)}
OUT=${OUT:-results}   # the tables and plots; e.g. results/episodes_1000 for a 1000-episode run of some methods
THREADS=${THREADS:-}   # MuJoCo threads (default all cores; THREADS=1 beside a training run)
NUM_ENVS=${NUM_ENVS:-100}   # episodes simulated at once; the draw of each episode depends on it
mkdir -p "$OUT" results
# --force: regenerating is this script's purpose (woi eval alone keeps another checkpoint's results)
# shellcheck disable=SC2086
woi eval $CKPTS --episodes "$EPISODES" --scenarios paper --num-envs "$NUM_ENVS" --out "$OUT" --force ${THREADS:+--threads "$THREADS"}
for ck in $CKPTS; do   # training curves: WoI's from-scratch run (to 6400; its two fine-tunes kept none), training_curve_<method>.png
  m=$(basename "$ck" .pt); m=${m#cpu_}
  if [ "$m" = woi ]; then png=results/aware_s0/training_curve.png; else png="results/training_curve_$m.png"; fi
  # a shipped policy holds no curve: its curve is the CSV beside the figure (woi slim --curve-csv)
  woi curves "${png%.png}.csv" -o "$png" --labels "cpu/$m"
done
