#!/usr/bin/env bash
# Lip sync of the bundled demo models on held-out speech (docs/demo.md): for every sequence of a
# `synth` dataset, five samples of codes (the bundled encoder and diffusion model, default
# sampler), the first meshed with the bundled head and identity, the truth meshed the same way,
# then `facetalk evaluate` (correlation, bilabial closure, lip vertex error, jitter, diversity).
#
# Usage: [MODEL=diffusion.safetensors WAV2VEC2=DIR RESOLUTION=64] scripts/evaluate_demo.sh
#        HELDOUT_DATASET OUT_DIR [SAMPLER FLAGS...]
#   e.g. scripts/evaluate_demo.sh target/demo-build/heldout target/eval-ddpm --sampler ddpm
set -euo pipefail
cd "$(dirname "$0")/.."
data=$1
out=$2
shift 2
ft=${CARGO_TARGET_DIR:-target}/release/facetalk
res=${RESOLUTION:-64}
model=${MODEL:-assets/demo/diffusion.safetensors}
encoder=()
if [[ -n ${WAV2VEC2:-} ]]; then encoder=(--wav2vec2 "$WAV2VEC2"); fi
mkdir -p "$out"
for seq in "$data"/subject_*/seq_*; do
  name=$(basename "$(dirname "$seq")")-$(basename "$seq")
  dir="$out/$name"
  mkdir -p "$dir"
  "$ft" sample "$seq/audio.wav" --model "$model" "${encoder[@]}" --samples 5 "$@" \
    -o "$dir/codes.safetensors"
  # OUT_DIR is scratch: a rerun with other models or flags replaces its meshes.
  "$ft" mesh "$dir/codes.0.safetensors" --nphm assets/demo/nphm.safetensors --overwrite \
    --id assets/demo/identity.bin --resolution "$res" --format pc2 -o "$dir/mesh"
  "$ft" mesh "$seq/truth.safetensors" --nphm assets/demo/nphm.safetensors --overwrite \
    --id assets/demo/identity.bin --resolution "$res" --format pc2 -o "$dir/truth"
  "$ft" evaluate "$dir/mesh" --phonemes "$seq/phonemes.tsv" --truth "$dir/truth" \
    --samples "$dir"/codes.?.safetensors -o "$dir/metrics.json"
done
# One line per clip and the mean: correlation, closure (fitted / truth), LVE, diversity.
python3 - "$out" <<'PY'
import json, pathlib, sys
rows = []
for m in sorted(pathlib.Path(sys.argv[1]).glob("*/metrics.json")):
    j = json.loads(m.read_text())
    c = j["bilabial_closure"]
    rows.append((m.parent.name, j["truth"]["correlation"], c["closed"], c["bilabials"],
                 j["truth"]["lip_vertex_error_mm"], j["diversity"].get("mouth", 0.0),
                 j["diversity"].get("upper_face", 0.0), j["jitter_mm"][0]))
print("clip | correlation | closure | LVE mm | diversity mouth | diversity upper face | jitter mm")
for r in rows:
    print(f"{r[0]} | {r[1]:.3f} | {r[2]}/{r[3]} | {r[4]:.2f} | {r[5]:.3f} | {r[6]:.3f} | {r[7]:.2f}")
n = len(rows)
closed, total = sum(r[2] for r in rows), sum(r[3] for r in rows)
print(f"mean | {sum(r[1] for r in rows)/n:.3f} | {closed}/{total} ({100*closed/max(total,1):.0f} %) | "
      f"{sum(r[4] for r in rows)/n:.2f} | {sum(r[5] for r in rows)/n:.3f} | {sum(r[6] for r in rows)/n:.3f} | "
      f"{sum(r[7] for r in rows)/n:.2f}")
PY
