#!/usr/bin/env bash
# Regenerate the README's media from the commands the README shows (run from the repository root).
set -euo pipefail
cmd=$(awk '/^## Set-up/{f=1} f && /^```bash/{getline; print; exit}' README.md | sed 's/.*&& //')
echo "main job: $cmd"
eval "${cmd/--out boids.gif/--out docs/media/boids.gif} --no-progress"
# the speed-against-error plot (the README's performance section), one torch thread
RDPE_TORCH_THREADS=1 python -m rdpe_torch.bench.speed_error --quick --out benchmarks/results
cp benchmarks/results/speed_error.png docs/media/speed_error.png
