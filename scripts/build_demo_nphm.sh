#!/usr/bin/env bash
# Rebuilds assets/demo-nphm/ from nothing, FaceTalk's own setting on the synthetic world: a
# learned neural head model and diffusion in its latent expression space (docs/demo.md, "The
# NPHM demo"):
#   synth (20 subjects x 4 sentences) -> train-nphm (a backward NPHM learned from them, with the
#   expression code of every training frame) -> train (the diffusion model on those codes with
#   the bundled encoder's features of their speech) -> fit-identity (a held-out subject from one
#   neutral scan) -> bundle, then the held-out evaluation beside the parametric demo's.
# The audio encoder is the parametric demo's (assets/demo/wav2vec2). Needs espeak-ng (Debian
# packages espeak-ng, libespeak-ng1). Fixed seeds throughout.
#
# Usage: [FACETALK=BINARY] scripts/build_demo_nphm.sh [WORK_DIR]   (default
# target/demo-nphm-build; a rerun resumes every stage from what WORK_DIR holds).
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/demo-nphm-build}
mkdir -p "$work"
if [[ -z ${FACETALK:-} ]]; then
  cargo build --release -p facetalk
fi
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
log() { echo "[$(date +%H:%M:%S)] $*"; }
start=$(date +%s)

# 1. Speech and captures: the training subjects, and four subjects with voices and sentences
#    none of them has (the held-out set: identities for fit-identity, speech for lip sync).
log "synth"
[[ -f $work/train/fingerprint.json ]] ||
  "$ft" synth configs/demo-corpus.toml -o "$work/train" --subjects 20 --sentences 4 --seed 11
[[ -f $work/heldout/fingerprint.json ]] ||
  "$ft" synth configs/demo-corpus.toml -o "$work/heldout" --subjects 4 --sentences 1 --seed 23

# 2. The head model (about 35 minutes on two cores; resumes from its checkpoint).
log "train-nphm"
"$ft" train-nphm "$work/train" --config configs/nphm-train.toml -o "$work/nphm"

# 3. The diffusion model on the learned codes of every training frame, with their speech;
#    the last subject's sequences are the validation set.
log "train"
manifest="$work/manifest.toml"
{
  echo "# The learned NPHM's codes of its training sequences with their speech."
  for codes in "$work"/nphm/sequences/subject_*_seq_*.safetensors; do
    name=$(basename "$codes" .safetensors)
    subject=${name%_seq_*}
    echo "[[sequence]]"
    echo "codes = \"$(realpath "$codes")\""
    echo "audio = \"$(realpath "$work/train/$subject/seq_${name##*_seq_}/audio.wav")\""
    if [[ $subject == subject_019 ]]; then echo "validation = true"; fi
  done
} > "$manifest"
"$ft" train --data "$manifest" --config configs/demo-nphm-diffusion.toml \
  --wav2vec2 assets/demo/wav2vec2 -o "$work/diffusion"

# 4. A held-out subject's identity from one neutral scan: the true neutral head, meshed.
log "fit-identity"
held="$work/heldout/subject_000"
python3 - "$work/neutral.safetensors" <<'PY'
import json, struct, sys
header = json.dumps({"expression": {"dtype": "F32", "shape": [1, 8], "data_offsets": [0, 32]},
                     "__metadata__": {"fps": "24"}}).encode()
header += b" " * (-len(header) % 8)
open(sys.argv[1], "wb").write(struct.pack("<Q", len(header)) + header + bytes(32))
PY
"$ft" mesh "$work/neutral.safetensors" --nphm "$work/heldout/head.safetensors" \
  --id "$held/identity.bin" --resolution 128 --ply -o "$work/neutral-scan"
"$ft" fit-identity "$work/neutral-scan/frame_00000.ply" --nphm "$work/nphm/nphm.safetensors" \
  -o "$work/identity.bin"

# 5. The bundle.
log "bundle"
mkdir -p assets/demo-nphm
cp "$work/nphm/nphm.safetensors" assets/demo-nphm/nphm.safetensors
cp "$work/diffusion/model.safetensors" assets/demo-nphm/diffusion.safetensors
cp "$work/identity.bin" assets/demo-nphm/identity.bin
du -sh assets/demo-nphm
log "built in $(( ($(date +%s) - start) / 60 )) min"

# 6. Held-out speech, both demos on the same clips (the truth meshed with each subject's own
#    parametric head; the diversity of the mouth and the upper face on the mesh vertices, as
#    the learned code names no regions).
log "evaluate"
export MESH_DIVERSITY=1 TRUTH_HEAD=dataset FACETALK=$ft
MODEL=assets/demo-nphm/diffusion.safetensors NPHM=assets/demo-nphm/nphm.safetensors \
  IDENTITY=assets/demo-nphm/identity.bin scripts/evaluate_demo.sh "$work/heldout" "$work/eval-nphm"
scripts/evaluate_demo.sh "$work/heldout" "$work/eval-parametric"
log "done in $(( ($(date +%s) - start) / 60 )) min"
