#!/usr/bin/env bash
# Rebuilds assets/demo/ and examples/ from nothing with the project's own commands, the paper's
# pipeline on the synthetic world (docs/demo.md):
#   corpus -> synth (speech, parametric-head motion, scans) -> train-encoder (wav2vec 2.0 as a
#   phoneme classifier) -> fit (expression codes from the scans) -> train (diffusion on the
#   fitted codes, a few training seeds, the best on validation speech) -> bundle, then the
#   held-out evaluation.
# Needs espeak-ng (Debian packages espeak-ng, libespeak-ng1). Fixed seeds throughout.
#
# Usage: [FACETALK=BINARY SEEDS=3] scripts/build_demo.sh [WORK_DIR]   (default
# target/demo-build; a rerun resumes every stage from what WORK_DIR holds). FACETALK: a facetalk
# binary to run instead of building one (a copy keeps a long build independent of later
# rebuilds). SEEDS: how many training seeds of the diffusion model to choose among.
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/demo-build}
mkdir -p "$work"
if [[ -z ${FACETALK:-} ]]; then
  cargo build --release -p facetalk
fi
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
jobs=${JOBS:-2}
log() { echo "[$(date +%H:%M:%S)] $*"; }
start=$(date +%s)

# 1. Speech and captures. Thirty subjects speak four sentences each and are scanned at 128^3
#    (the fitting set, in three parts: grammar sentences of two seeds and free text); four
#    hundred more speak eight sentences each (grammar and free text), scanned coarsely, only to
#    give the audio encoder more speech (with an accent more, and half of it in 39 voice
#    variants per accent instead of 9), and two speak its validation sentences in an accent of
#    their own; eight more speak free text of their own in that accent and in voice variants
#    that no other set uses, to choose the diffusion model's training seed; the held-out sets
#    have other sentences, spoken by the ten voices of an accent none of them uses and by ten
#    voice variants none of them uses. The fitting set runs beside the others.
log "synth"
"$ft" synth configs/demo-corpus.toml -o "$work/fit" --subjects 10 --sentences 4 --seed 1 &
fit_set=$!
"$ft" synth configs/demo-encoder-corpus.toml -o "$work/fit-b" --subjects 10 --sentences 4 \
  --seed 21
"$ft" synth configs/demo-free-corpus.toml -o "$work/fit-c" --subjects 10 --sentences 4 \
  --seed 31
"$ft" synth configs/demo-encoder-corpus.toml -o "$work/encoder-speech" --subjects 100 \
  --sentences 8 --seed 4 --resolution 24 --points 64
"$ft" synth configs/demo-free-corpus.toml -o "$work/encoder-free" --subjects 100 \
  --sentences 8 --seed 6 --resolution 24 --points 64
"$ft" synth configs/demo-encoder-speech.toml -o "$work/encoder-speech-voices" --subjects 100 \
  --sentences 8 --seed 4 --resolution 24 --points 64
"$ft" synth configs/demo-encoder-free.toml -o "$work/encoder-free-voices" --subjects 100 \
  --sentences 8 --seed 6 --resolution 24 --points 64
"$ft" synth configs/demo-validation.toml -o "$work/validation" --subjects 2 --seed 5 \
  --resolution 24 --points 64
for part in accent speakers; do
  "$ft" synth "configs/demo-validation-$part.toml" -o "$work/validation-$part" --subjects 4 \
    --seed 7 --resolution 24 --points 64
done
"$ft" synth configs/demo-heldout.toml -o "$work/heldout" --subjects 1 --seed 3
"$ft" synth configs/demo-heldout-speakers.toml -o "$work/heldout-speakers" --subjects 1 --seed 3
# Recorded human speech (scripts/real_speech.sh, docs/demo.md "Recorded speech"), its
# phoneme timings aligned by the encoder the build starts from (the committed bundle's, kept
# in WORK_DIR/aligner so a rerun aligns alike). Only the held-out English and Italian sets are
# read, to score the bundle (step 6): training on the French and Russian prompts did not help
# (docs/demo.md).
if [[ ! -d $work/aligner ]]; then
  mkdir -p "$work/aligner.tmp"
  cp assets/demo/wav2vec2/{config.json,model.safetensors,vocab.json} "$work/aligner.tmp/"
  mv "$work/aligner.tmp" "$work/aligner"
fi
FACETALK=$ft ENCODER=$work/aligner scripts/real_speech.sh "$work/real" > "$work/real.log" 2>&1
wait "$fit_set"

# 2. The audio encoder on one core (its frame accuracy on the validation speech in
#    encoder/validation.csv), beside
# 3. the expression codes fitted to the scans and their landmarks (configs/demo-fitting.toml),
#    one shard per remaining core: fitting does not need the encoder.
log "train-encoder beside fit"
RAYON_NUM_THREADS=1 "$ft" train-encoder "$work/fit" "$work/encoder-speech" "$work/encoder-free" \
  "$work/encoder-speech-voices" "$work/encoder-free-voices" --validate "$work/validation" \
  --config configs/encoder.toml -o "$work/encoder" \
  > "$work/encoder.log" 2>&1 &
encoder=$!
shards=$((jobs > 2 ? jobs - 1 : 1))
for half in fit fit-b fit-c; do
  codes=$work/codes${half#fit}
  for subject in "$work/$half"/subject_*; do
    name=$(basename "$subject")
    pids=()
    for ((i = 0; i < shards; i++)); do
      RAYON_NUM_THREADS=1 "$ft" fit "$subject" --nphm "$work/$half/head.safetensors" \
        --id "$subject/identity.bin" -o "$codes/$name" --shard "$i/$shards" \
        --config configs/demo-fitting.toml \
        > "$work/$half-$name-$i.log" 2>&1 &
      pids+=($!)
    done
    for pid in "${pids[@]}"; do wait "$pid"; done
  done
done
wait "$encoder"

# 4. The diffusion model on the fitted codes with the encoder's features of their audio.
log "train"
manifest="$work/manifest.toml"
{
  echo "# Fitted codes of the demo's fitting set with their speech (scripts/build_demo.sh)."
  for half in fit fit-b fit-c; do
    for codes in "$work/codes${half#fit}"/subject_*/seq_*.safetensors; do
      subject=$(basename "$(dirname "$codes")")
      seq=$(basename "$codes" .safetensors)
      echo "[[sequence]]"
      echo "codes = \"$(realpath "$codes")\""
      echo "audio = \"$(realpath "$work/$half/$subject/$seq/audio.wav")\""
    done
  done
} > "$manifest"
# Training seeds 0 .. SEEDS-1, each measured on the validation speech (shaped like the two
# held-out sets, 48 clips); the one with the highest mean correlation is bundled. The training
# seed alone moves held-out lip sync by 0.03 (docs/demo.md, "Choosing the training seed").
seeds=${SEEDS:-3}
for ((seed = 0; seed < seeds; seed++)); do
  run=$work/diffusion-$seed
  "$ft" train --data "$manifest" --config configs/demo-diffusion.toml --wav2vec2 "$work/encoder" \
    --seed "$seed" -o "$run"
  for part in accent speakers; do
    [[ -f $run/validation-$part/summary.json ]] && continue
    KEEP_MESHES=0 FACETALK=$ft MODEL=$run/model.safetensors WAV2VEC2=$work/encoder \
      NPHM=$work/fit/head.safetensors IDENTITY=$work/fit/subject_000/identity.bin \
      scripts/evaluate_demo.sh "$work/validation-$part" "$run/validation-$part" \
      > "$run/validation-$part.log" 2>&1
  done
done
chosen=$(python3 - "$work" "$seeds" <<'PY'
import json, sys
work, seeds = sys.argv[1], int(sys.argv[2])
def mean_correlation(seed):
    parts = [json.load(open(f"{work}/diffusion-{seed}/validation-{part}/summary.json"))
             for part in ("accent", "speakers")]
    return sum(p["correlation"] * p["clips"] for p in parts) / sum(p["clips"] for p in parts)
scores = {seed: mean_correlation(seed) for seed in range(seeds)}
for seed, score in scores.items():
    print(f"seed {seed}: validation correlation {score:.3f}", file=sys.stderr)
print(max(scores, key=scores.get))
PY
)
log "diffusion seed $chosen chosen on the validation speech"

# 5. The bundle: the parametric head, one fitting subject's identity, the encoder and the model.
log "bundle"
mkdir -p assets/demo/wav2vec2 examples/heldout
cp "$work/fit/head.safetensors" assets/demo/nphm.safetensors
cp "$work/fit/subject_000/identity.bin" assets/demo/identity.bin
cp "$work"/encoder/{config.json,model.safetensors,vocab.json} assets/demo/wav2vec2/
cp "$work/diffusion-$chosen/model.safetensors" assets/demo/diffusion.safetensors
# The README's recording (held-out voice and sentence) and two held-out clips with their
# phoneme timings and true motion, for the tests.
held="$work/heldout/subject_000"
cp "$held/seq_000/audio.wav" examples/speech.wav
for k in 1 2; do
  seq="$held/seq_00$k"
  cp "$seq/audio.wav" "examples/heldout/clip$k.wav"
  cp "$seq/phonemes.tsv" "examples/heldout/clip$k.phonemes.tsv"
  cp "$seq/truth.safetensors" "examples/heldout/clip$k.truth.safetensors"
done
du -sh assets/demo
log "built in $(( ($(date +%s) - start) / 60 )) min"

# 6. Held-out evaluation: every held-out clip animated by the bundled models and measured.
log "evaluate"
if [[ -z ${FACETALK:-} ]]; then
  cargo build --release -p facetalk  # the binary embeds the new bundle
fi
# The bundle's files on disk, whichever bundle a given binary embeds.
export FACETALK=$ft MODEL=assets/demo/diffusion.safetensors WAV2VEC2=assets/demo/wav2vec2
scripts/evaluate_demo.sh "$work/heldout" "$work/eval"
scripts/evaluate_demo.sh "$work/heldout-speakers" "$work/eval-speakers"
# The held-out recordings, scored against their aligned timings (no true motion).
KEEP_MESHES=0 scripts/evaluate_demo.sh "$work/real/heldout-en" "$work/eval-real-en"
KEEP_MESHES=0 scripts/evaluate_demo.sh "$work/real/heldout-it" "$work/eval-real-it"
log "done in $(( ($(date +%s) - start) / 60 )) min"
