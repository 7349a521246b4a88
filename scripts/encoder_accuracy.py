#!/usr/bin/env python3
"""Frame accuracy of a phoneme-classifier encoder on the features the diffusion model reads.

For every `synth` sequence of each DATASET: `facetalk features audio.wav --wav2vec2 ENCODER
--fps F` (the inference path), the encoder's `lm_head` on those features, and its most likely
phoneme against the phoneme sounding at each frame, read where `facetalk train-encoder` labels
a frame at that rate: the receptive-field centre (wav2vec2-base: 200 samples in) of the native
position the frame is interpolated from (align_corners = true). Phonemes outside the encoder's
`vocab.json` count as errors. Prints one line per dataset: frames right, frames, fraction.

Usage: [FACETALK=BINARY] scripts/encoder_accuracy.py ENCODER_DIR DATASET... [--fps 24]
Needs numpy and safetensors.
"""

import argparse
import json
import os
import pathlib
import subprocess
import tempfile
import wave

import numpy as np
from safetensors import safe_open

from synth_timings import phonemes

def conv_geometry(config):
    """Hop and receptive field (samples) of the conv stack in `config.json`."""
    hop, field = 1, 1
    for kernel, stride in zip(config["conv_kernel"], config["conv_stride"]):
        field += (kernel - 1) * hop
        hop *= stride
    return hop, field


def frame_samples(samples, frames, hop, field):
    """The 16 kHz sample each output frame is labelled at (as the trainer labels it)."""
    native = (samples - field) // hop + 1
    pos = np.arange(frames) * (native - 1) / max(frames - 1, 1)
    return pos * hop + field // 2


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("encoder", type=pathlib.Path)
    ap.add_argument("datasets", type=pathlib.Path, nargs="+")
    ap.add_argument("--fps", type=float, default=24.0)
    a = ap.parse_args()
    ft = os.environ.get("FACETALK", "target/release/facetalk")
    vocab = json.loads((a.encoder / "vocab.json").read_text())
    hop, field = conv_geometry(json.loads((a.encoder / "config.json").read_text()))
    with safe_open(str(a.encoder / "model.safetensors"), "np") as f:
        w, b = f.get_tensor("lm_head.weight"), f.get_tensor("lm_head.bias")
    with tempfile.TemporaryDirectory() as tmp:
        for dataset in a.datasets:
            right = total = 0
            for seq in sorted(dataset.glob("subject_*/seq_*")):
                out = pathlib.Path(tmp) / "features.safetensors"
                subprocess.run(
                    [ft, "features", str(seq / "audio.wav"), "--wav2vec2", str(a.encoder),
                     "--fps", str(a.fps), "-o", str(out)],
                    check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                with safe_open(str(out), "np") as f:
                    x = f.get_tensor("features")
                with wave.open(str(seq / "audio.wav")) as w16:
                    # The length `facetalk` resamples to: ceil(n * 16000 / rate).
                    samples = -(-w16.getnframes() * 16000 // w16.getframerate())
                predicted = (x @ w.T + b).argmax(1)
                rows = phonemes(seq / "phonemes.tsv")
                starts = np.array([ms for ms, _ in rows], np.float64)
                classes = np.array([vocab.get(p, -1) for _, p in rows])
                ms = frame_samples(samples, len(x), hop, field) / 16.0
                truth = classes[np.maximum(np.searchsorted(starts, ms, side="right") - 1, 0)]
                right += int((predicted == truth).sum())
                total += len(x)
            print(f"{dataset}\t{right}\t{total}\t{right / max(total, 1):.4f}")


if __name__ == "__main__":
    main()
