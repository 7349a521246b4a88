#!/usr/bin/env bash
# Ablations of the demo in the paper's spirit (its Tab. 2), each trained like the bundled
# diffusion model on the same fitted codes and measured like it on the held-out sentences
# (docs/demo.md):
#   no-augmentation  expression augmentation off (r = 1 instead of U(0.8, 1.2), Eq. 8);
#   random-encoder   the audio encoder at its seeded initialisation (train-encoder stopped
#                    after its first warm-up step) instead of the trained one;
#   no-alignment     no expression-audio alignment mask (Eq. 7): every frame's cross-attention
#                    attends to the whole clip's audio (model.alignment_mask = false; trains on
#                    Burn ops, several times slower than the host pass).
# Needs a finished scripts/build_demo.sh work folder (its fitted codes, manifest and held-out set).
#
# Usage: scripts/ablate_demo.sh [WORK_DIR]   (default target/demo-build)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/demo-build}
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
out="$work/ablations"
mkdir -p "$out"

sed 's/^\[training\]$/[training]\naugment_min = 1.0\naugment_max = 1.0/' \
  configs/demo-diffusion.toml > "$out/no-augmentation.toml"
"$ft" train --data "$work/manifest.toml" --config "$out/no-augmentation.toml" \
  --wav2vec2 "$work/encoder" -o "$out/no-augmentation"
MODEL="$out/no-augmentation/model.safetensors" WAV2VEC2="$work/encoder" \
  scripts/evaluate_demo.sh "$work/heldout" "$out/eval-no-augmentation"

"$ft" train-encoder "$work/fit" "$work/encoder-speech" "$work/encoder-free" \
  "$work/encoder-speech-voices" "$work/encoder-free-voices" \
  --config configs/encoder.toml -o "$out/random-encoder-weights" --steps 1
"$ft" train --data "$work/manifest.toml" --config configs/demo-diffusion.toml \
  --wav2vec2 "$out/random-encoder-weights" -o "$out/random-encoder"
MODEL="$out/random-encoder/model.safetensors" WAV2VEC2="$out/random-encoder-weights" \
  scripts/evaluate_demo.sh "$work/heldout" "$out/eval-random-encoder"

sed 's/^\[model\]$/[model]\nalignment_mask = false/' \
  configs/demo-diffusion.toml > "$out/no-alignment.toml"
"$ft" train --data "$work/manifest.toml" --config "$out/no-alignment.toml" \
  --wav2vec2 "$work/encoder" -o "$out/no-alignment"
MODEL="$out/no-alignment/model.safetensors" WAV2VEC2="$work/encoder" \
  scripts/evaluate_demo.sh "$work/heldout" "$out/eval-no-alignment"
