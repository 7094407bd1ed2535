#!/usr/bin/env bash
# Regenerates results/ from the shipped checkpoints (src/woi/checkpoints/cpu_*.pt: the WoI policy and
# the baselines/ablations trained so far): the paper's scenario suite (Table 2/3-style tables in
# Markdown/CSV/JSON with the paper's numbers beside ours, Fig. 3–5-style plots) and the training curve.
#   EPISODES=1000 bash scripts/make_results.sh      # the paper's 1000 episodes (default 100)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-100}
CKPTS=${CKPTS:-$(ls src/woi/checkpoints/cpu_*.pt)}
mkdir -p results
# shellcheck disable=SC2086
woi eval $CKPTS --episodes "$EPISODES" --scenarios paper --num-envs 100 --out results
python -m woi.rl.curve src/woi/checkpoints/cpu_woi.pt results/training_curve.png
for ck in $CKPTS; do   # one training curve per other method: results/training_curve_<method>.png
  m=$(basename "$ck" .pt); m=${m#cpu_}
  [ "$m" = woi ] || python -m woi.rl.curve "$ck" "results/training_curve_$m.png"
done
