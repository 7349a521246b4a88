#!/usr/bin/env bash
# Rebuilds assets/demo/diffusion.safetensors, the bundled demo diffusion model.
#
# Speech: examples/speech.wav plus sentences spoken by espeak-ng (apt install espeak-ng).
# Features: the bundled demo wav2vec 2.0 encoder. Codes: a fixed function of the features in
# half of the 16 dimensions (the demo's "mouth") and random pulses in the other half (its
# "blinks"); see crates/facetalk-diffusion/examples/make_demo_dataset.rs.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cargo build --release -p facetalk
cargo build --release -p facetalk-diffusion --example make_demo_dataset
target=${CARGO_TARGET_DIR:-target}/release
sentences=(
  "The quick brown fox jumps over the lazy dog."
  "She sells sea shells by the sea shore."
  "A journey of a thousand miles begins with a single step."
  "Peter Piper picked a peck of pickled peppers."
  "How much wood would a woodchuck chuck if a woodchuck could chuck wood?"
  "The rain in Spain stays mainly in the plain."
  "Every good boy deserves fudge, and every cat loves milk."
  "Look at the moon tonight, it is bright and full."
  "We will meet again at noon by the old oak tree."
  "Open the window, please, the room is far too warm."
  "My favourite colours are blue, green and a little bit of yellow."
  "Thank you very much for coming to see us today."
  "Bring me a cup of hot tea with lemon and honey."
  "The children played football in the park until sunset."
  "Please call me back when you have a free minute."
  "Fresh bread smells wonderful early in the morning."
  "Nobody knows exactly where the old map was hidden."
  "Turn left at the bridge and follow the river north."
  "Seven silver swans swam silently across the lake."
  "I would like to book a table for two at eight."
  "The museum opens at nine and closes at five."
  "Wind and waves broke against the rocky shore all night."
  "Could you spell your name for me once more?"
  "Music fills the hall as the orchestra begins to play."
)
cp examples/speech.wav "$work/speech00.wav"
for i in "${!sentences[@]}"; do
  espeak-ng -s 150 -w "$work/speech$(printf %02d $((i + 1))).wav" "${sentences[$i]}"
done
for wav in "$work"/*.wav; do
  "$target/facetalk" features "$wav" -o "${wav%.wav}.features.safetensors"
done
"$target/examples/make_demo_dataset" "$work" 16
"$target/facetalk" train --data "$work/manifest.toml" --config configs/demo-diffusion.toml -o "$work/run"
cp "$work/run/model.safetensors" assets/demo/diffusion.safetensors
echo "wrote assets/demo/diffusion.safetensors"
