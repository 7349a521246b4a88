#!/usr/bin/env bash
# A `train-nphm` model against the synthetic world's truth (docs/head-models.md, "Measured"):
#   1. training sequences: each sequence's learned codes meshed with its subject's learned
#      identity, against the parametric head meshed with the true codes: Chamfer distance,
#      normal consistency and the mouth opening's correlation (`facetalk evaluate --truth`);
#   2. held-out subjects: `fit-identity` from one neutral scan (the true neutral head's mesh
#      vertices): its report's Chamfer distance is the fitted head's against the whole truth
#      (for held-out rows, max_chamfer_mm holds the head -> truth direction).
#
# Usage: [RESOLUTION=128 SEQUENCES=4 FACETALK=BINARY]
#        scripts/evaluate_nphm.sh NPHM_DIR TRAIN_DATASET HELDOUT_DATASET OUT_DIR
#   NPHM_DIR: a train-nphm output (nphm.safetensors, identities/, sequences/).
#   Writes OUT_DIR/train/<sequence>/metrics.json, OUT_DIR/heldout/subject_NNN/identity.json and
#   OUT_DIR/summary.tsv.
set -euo pipefail
cd "$(dirname "$0")/.."
nphm=$1
train=$2
heldout=$3
out=$4
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
res=${RESOLUTION:-128}
sequences=${SEQUENCES:-4}
mkdir -p "$out/train" "$out/heldout"
summary="$out/summary.tsv"
printf 'set\tname\tchamfer_mm\tmax_chamfer_mm\tnormal_consistency\tmouth_correlation\n' >"$summary"
row() { # set name metrics.json
  python3 - "$1" "$2" "$3" >>"$summary" <<'PY'
import json, sys
t = json.load(open(sys.argv[3]))["truth"]
s = t["surface"]
print("\t".join([sys.argv[1], sys.argv[2], f"{s['mean_chamfer_mm']:.3f}",
                 f"{s['max_chamfer_mm']:.3f}", f"{s['mean_normal_consistency']:.4f}",
                 f"{t['correlation']:.3f}"]))
PY
}

# 1. Training sequences, the first SEQUENCES of them.
for codes in $(ls "$nphm"/sequences/*.safetensors | head -n "$sequences"); do
  name=$(basename "$codes" .safetensors)
  subject=${name%_seq_*}
  seq=seq_${name##*_seq_}
  dir="$out/train/$name"
  "$ft" mesh "$codes" --nphm "$nphm/nphm.safetensors" --id "$nphm/identities/$subject.bin" \
    -o "$dir/learned" --resolution "$res" --ply
  "$ft" mesh "$train/$subject/$seq/truth.safetensors" --nphm "$train/head.safetensors" \
    --id "$train/$subject/identity.bin" -o "$dir/truth" --resolution "$res" --ply
  "$ft" evaluate "$dir/learned" --truth "$dir/truth" --nphm "$nphm/nphm.safetensors" \
    -o "$dir/metrics.json"
  row train "$name" "$dir/metrics.json"
done

# 2. Held-out subjects: a neutral scan (the true head at zero expression, meshed), the fitted
#    canonical head against it (fit-identity's report: the scan here is the whole head).
python3 - "$out/neutral.safetensors" <<'PY'
import json, struct, sys
header = json.dumps({"expression": {"dtype": "F32", "shape": [1, 8], "data_offsets": [0, 32]},
                     "__metadata__": {"fps": "24"}}).encode()
header += b" " * (-len(header) % 8)
open(sys.argv[1], "wb").write(struct.pack("<Q", len(header)) + header + bytes(32))
PY
for sdir in "$heldout"/subject_*; do
  subject=$(basename "$sdir")
  dir="$out/heldout/$subject"
  "$ft" mesh "$out/neutral.safetensors" --nphm "$heldout/head.safetensors" \
    --id "$sdir/identity.bin" -o "$dir/truth" --resolution "$res" --ply
  "$ft" fit-identity "$dir/truth/frame_00000.ply" --nphm "$nphm/nphm.safetensors" \
    -o "$dir/identity.bin" --resolution "$res"
  python3 - "$subject" "$dir/identity.json" >>"$summary" <<'PY'
import json, sys
s = json.load(open(sys.argv[2]))["scans"][0]
c = s["chamfer_mm"]
print("\t".join(["heldout", sys.argv[1], f"{c['mean']:.3f}", f"{c['head_to_scan']:.3f}", "-",
                 "-"]))
PY
done
column -t "$summary"
