#!/usr/bin/env bash
# Train the CPU-size priors used by the experiments, in the background, logging to each run
# folder. Rerunning resumes each from its last checkpoint.   usage: scripts/train_priors.sh
set -u
cd "$(dirname "$0")/.."
for cfg in locomotion_cpu walk_jog_run_cpu; do
    out=runs/priors/$cfg
    mkdir -p "$out"
    .venv/bin/python main.py prior train --config resources/priors/$cfg.toml --out "$out" \
        --set progress_bar=false --set threads=1 >>"$out/log.txt" 2>&1
done
