#!/usr/bin/env python3
"""Write NPHM / DPHM checkpoints in the original on-disk layout, for testing convert_nphm.py
without the research-only weights.

The weights are taken from one of facetalk's fixture models (tests/fixtures/nphm), so the
converted result can be compared with the fixture exactly. Writes into OUT_DIR:
  backward: checkpoint_epoch_6000.tar (epoch, id_decoder, ex_decoder, optimizer, latent_codes, ...),
            configs.yaml, anchors_39.npy
  forward:  identity.tar and expression.tar (epoch, decoder_state_dict, latent_codes_state_dict,
            optimizer states), anchors_39.npy
and the latent code tables they hold as tables.pt and tables.safetensors (for checking exported
codes without torch).

    make_synthetic_nphm_checkpoint.py tests/fixtures/nphm/backward_small.safetensors OUT_DIR

tests/fixtures/nphm/torch/{backward,forward} were made this way (torch 2.15; the Rust reader's
tests read them).
"""
import json
import os
import sys

import numpy as np
import torch
import yaml
from safetensors import safe_open
from safetensors.torch import save_file


def main():
    fixture, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    with safe_open(fixture, "pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    config = json.loads(meta["config"])
    ids = {k[3:]: v for k, v in tensors.items() if k.startswith("id.")}
    exs = {k[3:]: v for k, v in tensors.items() if k.startswith("ex.")}
    np.save(os.path.join(out, "anchors_39.npy"), tensors["mean_anchors"].double().numpy())
    g = torch.Generator().manual_seed(0)
    id_table = 0.1 * torch.randn(5, config["id_dim"], generator=g)
    ex_table = 0.1 * torch.randn(7, config["exp_dim"], generator=g)
    # An optimiser state with tensors and integers, as Adam leaves it.
    first = next(iter(ids.values()))
    fake_optimizer = {
        "state": {0: {"step": torch.tensor(3.0), "exp_avg": torch.zeros_like(first), "exp_avg_sq": torch.zeros_like(first)}},
        "param_groups": [{"lr": 5e-4, "betas": (0.9, 0.999), "params": [0]}],
    }
    if meta["variant"] == "backward":
        torch.save(
            {
                "epoch": 6000,
                "id_decoder": ids,
                "ex_decoder": exs,
                "optimizer": fake_optimizer,
                "latent_codes": {"codebook.geo.embedding.weight": id_table, "codebook.exp.embedding.weight": ex_table},
                "latent_codes_val": {},
                "optimizer_lat": (fake_optimizer,),  # DPHM stores a 1-tuple (trailing comma)
            },
            os.path.join(out, "checkpoint_epoch_6000.tar"),
        )
        cfg = {"decoder": {"nneigh": config["nneigh"], "blend_std": config["blend_std"], "n_hyper": config["n_hyper"]}}
        with open(os.path.join(out, "configs.yaml"), "w") as f:
            yaml.safe_dump(cfg, f)
    else:
        for name, sd, table in [("identity", ids, id_table), ("expression", exs, ex_table)]:
            torch.save(
                {
                    "epoch": 1,
                    "decoder_state_dict": sd,
                    "optimizer_encoder_state_dict": fake_optimizer,
                    "latent_codes_state_dict": {"weight": table},
                },
                os.path.join(out, f"{name}.tar"),
            )
    tables = {"identity": id_table, "expression": ex_table}
    torch.save(tables, os.path.join(out, "tables.pt"))
    save_file(tables, os.path.join(out, "tables.safetensors"), metadata={"torch": torch.__version__})
    print(f"wrote {meta['variant']} checkpoint in the original layout to {out}")


if __name__ == "__main__":
    main()
