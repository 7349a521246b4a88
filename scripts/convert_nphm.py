#!/usr/bin/env python3
"""Convert original NPHM / DPHM checkpoints to facetalk's head-model safetensors.

Backward (DPHM `nphm_backward`, FaceTalk's head model): one checkpoint with `id_decoder` and
`ex_decoder`:

    convert_nphm.py backward --checkpoint checkpoints/checkpoint_epoch_6000.tar \
        --config configs.yaml --anchors anchors_39.npy -o nphm_backward.safetensors

Forward (released NPHM): separate identity and expression checkpoints, each with
`decoder_state_dict`:

    convert_nphm.py forward --identity-checkpoint id/checkpoint_epoch_15000.tar \
        --expression-checkpoint ex/checkpoint_epoch_2500.tar --anchors anchors_39.npy \
        -o nphm_forward.safetensors

`--export-identity ROW` / `--export-expression ROW` (repeatable) also write rows of the
checkpoints' latent code tables as code files (`identity_ROW.safetensors`, tensor `identity`;
`expression_ROW.safetensors`, tensor `expression`) into `--codes-dir`.

Output layout: original key names prefixed `id.` / `ex.`, `mean_anchors` (n, 3) f32, and
metadata `variant` plus a JSON `config` (nneigh, blend_std, n_hyper and the inferred sizes).
Needs torch, numpy, pyyaml and safetensors only (not the original repositories).
"""
import argparse
import json
import os
import sys

import numpy as np
import torch
import yaml
from safetensors.torch import save_file


def load_checkpoint(path):
    # Zip-pickle `.tar` files from torch.save; optimizer states need weights_only=False.
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - report any unreadable file the same way
        sys.exit(f"{path}: cannot read checkpoint: {e}")


def find_key(tree, names):
    """First value under any of `names`, searched depth-first through nested dicts."""
    if isinstance(tree, dict):
        for name in names:
            if name in tree and not isinstance(tree[name], dict):
                return tree[name]
        for value in tree.values():
            found = find_key(value, names)
            if found is not None:
                return found
    return None


def read_config(path):
    if path is None:
        return {}
    with open(path) as f:
        tree = yaml.safe_load(f) or {}
    out = {}
    for key, names in [
        ("nneigh", ["nneigh", "num_neighbors", "n_neighbors"]),
        ("blend_std", ["blend_std"]),
        ("n_hyper", ["n_hyper"]),
    ]:
        value = find_key(tree, names)
        if value is not None:
            out[key] = value
    return out


def state_dict(ckpt, key, path):
    if key not in ckpt:
        sys.exit(f"{path}: no `{key}` in the checkpoint (found: {', '.join(sorted(ckpt))})")
    return {k: v.detach().float().contiguous() for k, v in ckpt[key].items() if torch.is_tensor(v)}


def write_codes(table, rows, name, codes_dir):
    os.makedirs(codes_dir, exist_ok=True)
    for row in rows:
        if not 0 <= row < table.shape[0]:
            sys.exit(f"{name} row {row} is outside the table of {table.shape[0]} codes")
        out = os.path.join(codes_dir, f"{name}_{row}.safetensors")
        save_file({name: table[row].float().contiguous()}, out, metadata={"row": str(row)})
        print(f"wrote {out}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("variant", choices=["forward", "backward"])
    p.add_argument("--checkpoint", help="backward: checkpoint with id_decoder / ex_decoder")
    p.add_argument("--identity-checkpoint", help="forward: identity checkpoint")
    p.add_argument("--expression-checkpoint", help="forward: expression checkpoint")
    p.add_argument("--config", help="configs.yaml next to the checkpoint (K, blend_std, n_hyper)")
    p.add_argument("--anchors", required=True, help="mean anchors, e.g. assets/anchors_39.npy")
    p.add_argument("--export-identity", type=int, action="append", default=[])
    p.add_argument("--export-expression", type=int, action="append", default=[])
    p.add_argument("--codes-dir", default=".")
    p.add_argument("-o", "--output", required=True)
    a = p.parse_args()

    anchors = np.load(a.anchors).astype(np.float32)
    if anchors.ndim != 2 or anchors.shape[1] != 3:
        sys.exit(f"{a.anchors}: anchors must be (n, 3), found {anchors.shape}")
    config = read_config(a.config)
    tensors = {"mean_anchors": torch.from_numpy(anchors)}

    if a.variant == "backward":
        if not a.checkpoint:
            sys.exit("backward models need --checkpoint")
        ckpt = load_checkpoint(a.checkpoint)
        ids = state_dict(ckpt, "id_decoder", a.checkpoint)
        exs = state_dict(ckpt, "ex_decoder", a.checkpoint)
        # Geometry only: MonoNPHM's colour branch is not part of the SDF.
        ids = {k: v for k, v in ids.items() if not k.startswith(("aggr_app.", "communcation_bottleneck"))}
        codes = ckpt.get("latent_codes", {})
        id_table = codes.get("codebook.geo.embedding.weight")
        ex_table = codes.get("codebook.exp.embedding.weight")
        config.setdefault("nneigh", 8)
        config.setdefault("blend_std", 4.0)
        config.setdefault("n_hyper", 2)
    else:
        if not (a.identity_checkpoint and a.expression_checkpoint):
            sys.exit("forward models need --identity-checkpoint and --expression-checkpoint")
        id_ckpt = load_checkpoint(a.identity_checkpoint)
        ex_ckpt = load_checkpoint(a.expression_checkpoint)
        ids = state_dict(id_ckpt, "decoder_state_dict", a.identity_checkpoint)
        exs = state_dict(ex_ckpt, "decoder_state_dict", a.expression_checkpoint)
        id_table = id_ckpt.get("latent_codes_state_dict", {}).get("weight")
        ex_table = ex_ckpt.get("latent_codes_state_dict", {}).get("weight")
        config["n_hyper"] = 0

    tensors.update({f"id.{k}": v for k, v in ids.items()})
    tensors.update({f"ex.{k}": v for k, v in exs.items()})
    pos0 = ids["mlp_pos.0.weight"]
    lat_glob = pos0.shape[1]
    n = anchors.shape[0]
    compressor = exs["compressor.0.weight"]
    id_dim = compressor.shape[1] - 3 * n
    config.update(
        variant=a.variant,
        n_anchors=n,
        lat_dim_glob=lat_glob,
        lat_dim_loc=(id_dim - lat_glob) // (n + 1),
        id_dim=id_dim,
        exp_dim=exs["defDeepSDF.lin0.weight"].shape[1] - 3 - compressor.shape[0],
        pos_mlp_dim=pos0.shape[0],
        compressed_dim=compressor.shape[0],
    )
    save_file(tensors, a.output, metadata={"variant": a.variant, "config": json.dumps(config, sort_keys=True)})
    print(f"wrote {a.output}: {a.variant}, {len(tensors)} tensors, config {json.dumps(config, sort_keys=True)}")

    for rows, table, name in [(a.export_identity, id_table, "identity"), (a.export_expression, ex_table, "expression")]:
        if rows:
            if table is None:
                sys.exit(f"the checkpoint has no {name} code table")
            write_codes(table, rows, name, a.codes_dir)


if __name__ == "__main__":
    main()
