#!/usr/bin/env bash
# Lip sync of the bundled demo models on held-out speech (docs/demo.md): for every sequence of a
# `synth` dataset, five samples of codes (the bundled encoder and diffusion model, default
# sampler), each meshed with the bundled head and identity, the truth meshed the same way, then
# `facetalk evaluate` per sample (correlation, bilabial closure, lip vertex error, jitter; the
# diversity over the five). The summary averages over samples and clips: one sample of six short
# clips moves the correlation by +-0.04 from seed to seed.
#
# Usage: [MODEL=diffusion.safetensors WAV2VEC2=DIR NPHM=head.safetensors IDENTITY=code.bin
#         RESOLUTION=64 MEASURED=5 FACETALK=BINARY FEATURES=DIR]
#         scripts/evaluate_demo.sh HELDOUT_DATASET OUT_DIR [SAMPLER FLAGS...]
#   e.g. scripts/evaluate_demo.sh target/demo-build/heldout target/eval-ddpm --sampler ddpm
#   MEASURED: how many of the five samples are meshed and measured (1 is the fast check).
#   FEATURES: sample from DIR/subject_XXX-seq_YYY.safetensors (`facetalk sample --features`)
#   instead of encoding each clip's audio (scripts/probe_condition.py writes such folders).
#   KEEP_MESHES=0: drop each clip's meshes once measured (codes and metrics stay): 24 clips
#   keep about 2.3 GB of meshes otherwise.
#   STREAM=1: the codes of `facetalk stream` (seeds 0-4, the SAMPLER FLAGS then being stream
#   flags too) instead of `facetalk sample`: streamed against offline lip sync
#   (docs/streaming.md).
#   MESH_FLAGS: more flags for meshing the samples (not the truth), e.g. "--no-smoothing".
#   MESH_DIVERSITY=1: the diversity on the measured samples' mesh vertices, mouth and upper
#   face (`evaluate --sample-meshes`), instead of on the codes: for a head model whose code
#   names no face regions (a learned NPHM); needs MEASURED >= 2.
#   TRUTH_HEAD=dataset: the truth meshed with the dataset's own head and each subject's own
#   identity instead of NPHM / IDENTITY, for a head model whose codes are not the synthetic
#   world's (the NPHM demo, scripts/build_demo_nphm.sh; no lip vertex error then, the
#   topologies differ).
set -euo pipefail
cd "$(dirname "$0")/.."
data=$1
out=$2
shift 2
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
res=${RESOLUTION:-64}
model=${MODEL:-assets/demo/diffusion.safetensors}
head=(--nphm "${NPHM:-assets/demo/nphm.safetensors}" --id "${IDENTITY:-assets/demo/identity.bin}")
measured=${MEASURED:-5}
encoder=()
if [[ -n ${WAV2VEC2:-} ]]; then encoder=(--wav2vec2 "$WAV2VEC2"); fi
mkdir -p "$out"
rm -f "$out/summary.json"
for seq in "$data"/subject_*/seq_*; do
  name=$(basename "$(dirname "$seq")")-$(basename "$seq")
  dir="$out/$name"
  mkdir -p "$dir"
  input=("$seq/audio.wav" "${encoder[@]}")
  if [[ -n ${FEATURES:-} ]]; then input=(--features "$FEATURES/$name.safetensors"); fi
  if [[ ${STREAM:-0} == 1 ]]; then
    # A stream's output does not depend on the pace of its input: read as fast as it goes.
    for ((k = 0; k < 5; k++)); do
      "$ft" stream --input "$seq/audio.wav" "${encoder[@]}" --model "$model" "${head[@]}" \
        --seed "$k" "$@" --format arkit-csv -o "$dir/stream.$k" > /dev/null
      cp "$dir/stream.$k/codes.safetensors" "$dir/codes.$k.safetensors"
    done
  else
    "$ft" sample "${input[@]}" --model "$model" --samples 5 "$@" -o "$dir/codes.safetensors"
  fi
  # OUT_DIR is scratch: a rerun with other models or flags replaces its meshes. Recordings
  # (scripts/real_speech.sh) have no true motion: they are scored against their timings alone.
  truth=()
  if [[ -f $seq/truth.safetensors ]]; then
    truth_head=("${head[@]}")
    if [[ ${TRUTH_HEAD:-} == dataset ]]; then
      truth_head=(--nphm "$data/head.safetensors" --id "$(dirname "$seq")/identity.bin")
    fi
    "$ft" mesh "$seq/truth.safetensors" "${truth_head[@]}" --overwrite --resolution "$res" \
      --format pc2 -o "$dir/truth"
    truth=(--truth "$dir/truth")
  fi
  rm -f "$dir"/metrics*.json
  for ((k = 0; k < measured; k++)); do
    # shellcheck disable=SC2086 # MESH_FLAGS is a list of flags
    "$ft" mesh "$dir/codes.$k.safetensors" "${head[@]}" --overwrite --resolution "$res" \
      --format pc2 ${MESH_FLAGS:-} -o "$dir/mesh.$k"
  done
  for ((k = 0; k < measured; k++)); do
    diversity=()
    if ((k == 0)); then
      if [[ ${MESH_DIVERSITY:-0} == 1 ]]; then
        diversity=(--sample-meshes "$dir"/mesh.?)
      else
        diversity=(--samples "$dir"/codes.?.safetensors)
      fi
    fi
    "$ft" evaluate "$dir/mesh.$k" --nphm "${head[1]}" --phonemes "$seq/phonemes.tsv" "${truth[@]}" \
      "${diversity[@]}" -o "$dir/metrics.$k.json"
  done
  if [[ ${KEEP_MESHES:-1} == 0 ]]; then rm -rf "$dir"/mesh.?; fi
  if [[ ${KEEP_MESHES:-1} == 0 ]]; then rm -rf "$dir/truth"; fi
done
# One line per clip and the mean: correlation, closure, LVE and jitter over the measured samples,
# diversity (Eq. 20 and relative: 0 = the samples agree, 1.41 = independent) over all five. The
# same figures go to OUT_DIR/summary.json (written last: its presence means the set is done).
"$ft" evaluate --dataset "$out" --measured "$measured" -o "$out/summary.json"
