#!/usr/bin/env python3
"""Other audio conditions for the demo's diffusion model, to find where the lip sync is lost
(docs/demo.md, "Where the lip sync is lost").

Writes a training manifest whose sequences carry precomputed features (`features = ...`, which
`facetalk train` reads instead of encoding audio) and the same condition for every clip of the
held-out datasets, for `FEATURES=OUT/DATASET scripts/evaluate_demo.sh`:

  features      the encoder's features at 24 fps, as `facetalk train` and `sample` compute them
  mean-removed  the same less their mean over the utterance
  posteriors    the encoder's phoneme posteriors (softmax of its `lm_head` on the features)
  argmax        the most likely phoneme, one-hot
  truth         the phoneme spoken at each frame (phonemes.tsv), one-hot: a perfect encoder

`--context K` stacks each frame with K frames on either side (edges repeated).

Usage: python3 scripts/probe_condition.py --work WORK --wav2vec2 ENCODER \
           --heldout WORK/heldout WORK/heldout-speakers --condition truth --context 3 -o OUT
       (FACETALK=BINARY; needs numpy and safetensors.) It prints the condition's width: set
       `model.audio_dim` to it in the config that `facetalk train --data OUT/manifest.toml` uses.
"""

import argparse
import os
import pathlib
import re
import subprocess

import numpy as np
from safetensors import safe_open
from safetensors.numpy import save_file

from synth_timings import phonemes

FPS = 24.0


def encode(ft, wav, encoder, out, frames=None):
    """`facetalk features` of `wav` (cached in `out`)."""
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        cmd = [ft, "features", str(wav), "--wav2vec2", str(encoder), "-o", str(out)]
        if frames is not None:
            cmd += ["--frames", str(frames)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with safe_open(str(out), "np") as f:
        return f.get_tensor("features")


def spoken(tsv, frames, vocab):
    """One-hot [frames, |vocab| + 1] of the phoneme at each frame's time (the last column:
    before the first phoneme, or a phoneme training never saw)."""
    rows = phonemes(tsv)
    x = np.zeros((frames, len(vocab) + 1), np.float32)
    for t in range(frames):
        ms = t * 1000.0 / FPS
        current = [p for start, p in rows if start <= ms]
        x[t, vocab.get(current[-1], len(vocab)) if current else len(vocab)] = 1.0
    return x


def with_context(x, k):
    n = len(x)
    idx = np.clip(np.arange(n)[:, None] + np.arange(-k, k + 1)[None, :], 0, n - 1)
    return x[idx].reshape(n, -1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=pathlib.Path, required=True)
    ap.add_argument("--wav2vec2", type=pathlib.Path, required=True)
    ap.add_argument("--heldout", type=pathlib.Path, nargs="+", required=True)
    ap.add_argument("--condition", required=True,
                    choices=["features", "mean-removed", "posteriors", "argmax", "truth"])
    ap.add_argument("--context", type=int, default=0)
    ap.add_argument("-o", "--output", type=pathlib.Path, required=True)
    a = ap.parse_args()
    ft = os.environ.get("FACETALK", "target/release/facetalk")
    raw = a.output / "raw"

    manifest = (a.work / "manifest.toml").read_text()
    training = re.findall(r'codes = "([^"]+)"\naudio = "([^"]+)"', manifest)
    if not training:
        raise SystemExit(f"{a.work / 'manifest.toml'}: no [[sequence]] with codes and audio")
    vocab = {}
    for _, wav in training:
        for _, p in phonemes(pathlib.Path(wav).parent / "phonemes.tsv"):
            vocab.setdefault(p, len(vocab))
    with safe_open(str(a.wav2vec2 / "model.safetensors"), "np") as f:
        head = (f.get_tensor("lm_head.weight"), f.get_tensor("lm_head.bias")) \
            if "lm_head.weight" in f.keys() else None
    if a.condition in ("posteriors", "argmax") and head is None:
        raise SystemExit(f"{a.wav2vec2}: no lm_head.* (a phoneme classifier is needed)")

    def condition(wav, frames, cache):
        if a.condition == "truth":
            x = spoken(pathlib.Path(wav).parent / "phonemes.tsv", frames, vocab)
        else:
            x = encode(ft, wav, a.wav2vec2, cache, frames)
            if a.condition == "mean-removed":
                x = x - x.mean(0, keepdims=True)
            elif a.condition in ("posteriors", "argmax"):
                z = x @ head[0].T + head[1]
                if a.condition == "argmax":
                    x = np.eye(z.shape[1], dtype=np.float32)[z.argmax(1)]
                else:
                    e = np.exp(z - z.max(1, keepdims=True))
                    x = e / e.sum(1, keepdims=True)
        return with_context(x, a.context).astype(np.float32)

    lines = [f"# {a.condition}, context {a.context} (scripts/probe_condition.py)"]
    for i, (codes, wav) in enumerate(training):
        with safe_open(codes, "np") as f:
            frames = f.get_tensor("expression").shape[0]
        dst = a.output / "train" / f"seq_{i:04d}.safetensors"
        dst.parent.mkdir(parents=True, exist_ok=True)
        save_file({"features": condition(wav, frames, raw / "train" / dst.name)}, str(dst))
        lines += ["[[sequence]]", f'codes = "{codes}"', f'features = "{dst.resolve()}"']
    (a.output / "manifest.toml").write_text("\n".join(lines) + "\n")
    for dataset in a.heldout:
        for seq in sorted(dataset.glob("subject_*/seq_*")):
            name = f"{seq.parent.name}-{seq.name}.safetensors"
            wav = seq / "audio.wav"
            # The frame count `facetalk sample` gives the clip: its features at 24 fps.
            frames = len(encode(ft, wav, a.wav2vec2, raw / dataset.name / name))
            dst = a.output / dataset.name / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            save_file({"features": condition(wav, frames, raw / dataset.name / name)}, str(dst))
    with safe_open(str(dst), "np") as f:
        print(f.get_tensor("features").shape[1])


if __name__ == "__main__":
    main()
