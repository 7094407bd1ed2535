#!/usr/bin/env bash
# Regenerates results/ from the shipped policy: the paper's scenario suite (Table 2-style tables in
# Markdown/CSV/JSON with the paper's numbers beside ours, Fig. 3–5-style plots) and the training curve.
#   EPISODES=1000 bash scripts/make_results.sh      # the paper's 1000 episodes (default 100)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-100}
CKPT=${CKPT:-src/woi/checkpoints/cpu_woi.pt}
mkdir -p results
woi eval "$CKPT" --episodes "$EPISODES" --scenarios paper --num-envs 100 --out results
python -m woi.rl.curve "$CKPT" results/training_curve.png
