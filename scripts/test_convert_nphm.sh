#!/usr/bin/env bash
# Round trip of the converter on synthetic checkpoints in the original layout (not run by CI;
# needs torch, numpy, pyyaml, safetensors): fixture -> original layout -> convert_nphm.py ->
# compare with the fixture, tensor by tensor, and query the converted model with facetalk.
# Usage: scripts/test_convert_nphm.sh [PYTHON]
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for variant in backward forward; do
  fixture=tests/fixtures/nphm/${variant}_small.safetensors
  "$python" scripts/make_synthetic_nphm_checkpoint.py "$fixture" "$tmp/$variant"
  if [ "$variant" = backward ]; then
    "$python" scripts/convert_nphm.py backward --checkpoint "$tmp/$variant/checkpoint_epoch_6000.tar" \
      --config "$tmp/$variant/configs.yaml" --anchors "$tmp/$variant/anchors_39.npy" \
      --export-identity 2 --export-expression 4 --codes-dir "$tmp/$variant" -o "$tmp/$variant.safetensors"
  else
    "$python" scripts/convert_nphm.py forward --identity-checkpoint "$tmp/$variant/identity.tar" \
      --expression-checkpoint "$tmp/$variant/expression.tar" --anchors "$tmp/$variant/anchors_39.npy" \
      --export-identity 2 --export-expression 4 --codes-dir "$tmp/$variant" -o "$tmp/$variant.safetensors"
  fi
  "$python" - "$fixture" "$tmp/$variant.safetensors" "$tmp/$variant" <<'PY'
import json, sys, torch
from safetensors import safe_open
fixture, converted, codes = sys.argv[1:]
with safe_open(fixture, "pt") as f, safe_open(converted, "pt") as g:
    want = {k for k in f.keys() if k.startswith(("id.", "ex.", "mean_anchors"))}
    assert set(g.keys()) == want, set(g.keys()) ^ want
    for k in want:
        assert torch.equal(f.get_tensor(k), g.get_tensor(k)), k
    fc, gc = json.loads(f.metadata()["config"]), json.loads(g.metadata()["config"])
    for k in ["n_hyper", "id_dim", "exp_dim", "lat_dim_glob", "lat_dim_loc", "pos_mlp_dim", "compressed_dim"]:
        assert fc[k] == gc[k], (k, fc[k], gc[k])
    for k in ["nneigh", "blend_std"]:
        if k in fc:
            assert fc[k] == gc[k], (k, fc[k], gc[k])
tables = torch.load(f"{codes}/tables.pt")
with safe_open(f"{codes}/identity_2.safetensors", "pt") as f:
    assert torch.equal(f.get_tensor("identity"), tables["identity"][2])
with safe_open(f"{codes}/expression_4.safetensors", "pt") as f:
    assert torch.equal(f.get_tensor("expression"), tables["expression"][4])
print(f"{converted}: identical to {fixture}")
PY
  cargo run --release -q -p facetalk -- info "$tmp/$variant.safetensors"
done
echo "convert_nphm round trip: OK"
