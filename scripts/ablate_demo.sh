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
# Usage: [SEED=N] scripts/ablate_demo.sh [WORK_DIR]   (default target/demo-build; SEED: the
# training seed, that of the bundled model to compare with it, the one build_demo.sh chose)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/demo-build}
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
out="$work/ablations"
mkdir -p "$out"

# ablate NAME CONFIG ENCODER: the diffusion model trained with CONFIG on ENCODER's features,
# measured on the held-out sentences.
ablate() {
  "$ft" train --data "$work/manifest.toml" --config "$2" --wav2vec2 "$3" --seed "${SEED:-0}" \
    -o "$out/$1"
  MODEL="$out/$1/model.safetensors" WAV2VEC2="$3" \
    scripts/evaluate_demo.sh "$work/heldout" "$out/eval-$1"
}

sed 's/^\[training\]$/[training]\naugment_min = 1.0\naugment_max = 1.0/' \
  configs/demo-diffusion.toml > "$out/no-augmentation.toml"
ablate no-augmentation "$out/no-augmentation.toml" "$work/encoder"

"$ft" train-encoder "$work/fit" "$work/encoder-speech" "$work/encoder-free" \
  "$work/encoder-speech-voices" "$work/encoder-free-voices" \
  --config configs/encoder.toml -o "$out/random-encoder-weights" --steps 1
ablate random-encoder configs/demo-diffusion.toml "$out/random-encoder-weights"

sed 's/^\[model\]$/[model]\nalignment_mask = false/' \
  configs/demo-diffusion.toml > "$out/no-alignment.toml"
ablate no-alignment "$out/no-alignment.toml" "$work/encoder"
