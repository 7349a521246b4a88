#!/usr/bin/env bash
# wav2vec2-base forward, Burn (flex) against PyTorch + transformers, alternating in one run so
# both see the same machine state. Usage: scripts/bench_wav2vec2.sh [PYTHON]
# PYTHON must have torch and transformers (e.g. a venv made with `pip install torch transformers`).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-python3}
cargo build --release -q -p facetalk-audio --benches
for round in 1 2; do
  echo "== round $round"
  cargo bench -q -p facetalk-audio --bench wav2vec2 -- --seconds 10 --repeats 3 | grep -E "wav2vec2-base 10 s \("
  "$python" scripts/bench_wav2vec2_torch.py --seconds 10 --repeats 3 --threads 2
done
