#!/usr/bin/env bash
# Every speed row of docs/benchmarks.md in one run: the project's benchmarks against the PyTorch
# scripts in scripts/, alternating (ours, then PyTorch, per workload) for two rounds on the same
# threads, then the main job on the bundled demo on 1 and 2 threads. Prints a Markdown table with
# the CPU model and flags; ratios > 1 mean facetalk is faster.
#
#   scripts/bench_all.sh PYTHON [THREADS] [ROUNDS]
#
# PYTHON: an environment with torch and transformers (`pip install torch transformers`); never
# needed by the tests. Takes about 20 minutes on a 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:?usage: scripts/bench_all.sh PYTHON [THREADS] [ROUNDS]}
threads=${2:-2}
rounds=${3:-2}
export RAYON_NUM_THREADS=$threads
log=$(mktemp -d)  # raw outputs, kept (the table's last line names the folder)
bin="${CARGO_TARGET_DIR:-target}/release/facetalk"

cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
flags=$(grep -m1 "^flags" /proc/cpuinfo | tr ' ' '\n' |
  grep -E '^(avx2|fma|avx512f|avx512_bf16|avx512_fp16|amx_bf16|amx_int8)$' | tr '\n' ' ')

echo "building benchmarks and the CLI ..." >&2
cargo bench --workspace --no-run -q 2>/dev/null
cargo build --release --workspace --bins -q
bench() { cargo bench -q --workspace --bench "$@" 2>/dev/null; }
# The first number after a pattern in a log.
number_after() { grep -m1 -oP "$2\\K[0-9.]+" "$1" || echo "?"; }

for round in $(seq 1 "$rounds"); do
  echo "round $round: wav2vec 2.0" >&2
  bench wav2vec2 -- --seconds 10 --repeats 3 --precision f32,bf16 >"$log/w2v.rust.$round"
  "$python" scripts/bench_wav2vec2_torch.py --seconds 10 --repeats 3 --threads "$threads" \
    --bf16 >"$log/w2v.torch.$round"
  echo "round $round: diffusion" >&2
  bench diffusion -- --seconds 4 --train-steps 3 --forward host,bf16 >"$log/diff.rust.$round"
  "$python" scripts/bench_diffusion_torch.py --seconds 4 --threads "$threads" >"$log/diff.torch.$round"
  echo "round $round: head models and fitting" >&2
  bench nphm -- --points 25000 --repeats 3 >"$log/nphm.rust.$round"
  bench fit -- --iterations 2 --points 5000 >"$log/fit.rust.$round"
  "$python" scripts/bench_nphm_torch.py --points 25000 --repeats 2 --threads "$threads" \
    --fit-window 10 --fit-points 5000 >"$log/nphm.torch.$round"
done

echo "the main job on the bundled demo" >&2
main_job() {
  local out="$log/animate.$1"
  RAYON_NUM_THREADS=$1 "$bin" animate examples/speech.wav \
    --id assets/demo/identity.bin -o "$out" >"$out.log" 2>&1 || true
  local rtf
  rtf=$(grep -oP '"real_time_factor": \K[0-9.]+' "$out/report.json" 2>/dev/null) ||
    { echo "? (see $out.log)"; return; }
  printf "%.2f" "$rtf"
}
rtf1=$(main_job 1)
rtf2=$(main_job "$threads")

row() { # label, ours round 1, ours round 2, theirs round 1, theirs round 2, unit
  local ratio
  ratio=$(awk -v a="$2" -v b="$3" -v c="$4" -v d="$5" \
    'BEGIN { if (a+0 > 0 && b+0 > 0) printf "%.2f / %.2f", c / a, d / b; else print "?" }')
  echo "| $1 | $2 / $3 $6 | $4 / $5 $6 | $ratio |"
}
both() { # file stem, side, pattern: the first and the last round
  echo "$(number_after "$log/$1.$2.1" "$3") $(number_after "$log/$1.$2.$rounds" "$3")"
}

echo
echo "CPU: $cpu ($flags), $threads threads, $(date -u +%Y-%m-%d)"
echo
echo "| workload (round 1 / round $rounds) | facetalk | PyTorch | PyTorch time / ours |"
echo "|---|---|---|---|"
row "wav2vec 2.0 base, 10 s of audio" $(both w2v rust 'wav2vec2-base 10 s \([^)]*\): *') \
  $(both w2v torch 'threads: *') s
row "wav2vec 2.0 base, 10 s at 24 fps (conv features interpolated, as FaceTalk runs it)" \
  $(both w2v rust 'at 24 fps \([^)]*\): *') $(both w2v torch 'at 24 fps \([^)]*\), [0-9]+ threads: *') s
row "wav2vec 2.0 base, 10 s, bf16 (ours: --precision bf16; PyTorch: CPU autocast)" \
  $(both w2v rust 'wav2vec2-base 10 s \([^)]*bf16 ops\): *') \
  $(both w2v torch '10.0 s, bf16 autocast, [0-9]+ threads: *') s
row "wav2vec 2.0 base, 10 s at 24 fps, bf16 (the same)" \
  $(both w2v rust 'at 24 fps \([^)]*bf16 ops\): *') $(both w2v torch 'fps, bf16 autocast, [0-9]+ threads: *') s
row "diffusion training step, paper size, 32 x 48 frames" $(both diff rust 'training \(host\): ') \
  $(both diff torch 'training: ') s
row "DDIM-50, w = 2, per second of audio" $(both diff rust 'Ddim-50 \(host\) *') \
  $(both diff torch '50 guided network calls: ') s
row "DDIM-50, w = 2, bf16 (ours: --precision bf16; PyTorch: CPU autocast)" \
  $(both diff rust 'Ddim-50 \(bf16\) *') $(both diff torch '50 guided network calls, bf16 autocast: ') s
row "backward NPHM posed SDF, full size, per query" \
  $(both nphm rust 'backward posed SDF \(deformation \+ kNN identity\) *') \
  $(both nphm torch 'pytorch backward posed SDF *') us
row "forward NPHM deformation, per query" $(both nphm rust 'forward deformation *') \
  $(both nphm torch 'pytorch forward deformation *') us
row "forward NPHM identity (ours: negligible members skipped), per query" \
  $(both nphm rust 'forward identity, negligible members skipped *') \
  $(both nphm torch 'pytorch forward identity, every member *') us
row "fitting iteration, full size, 10 frames x 5,000 points, forward + backward" \
  $(both fit rust 'points: ') $(both nphm torch 'points: ') s
echo
echo "Main job (facetalk animate examples/speech.wav on the bundled demo, 128^3, OBJ): real-time" \
  "factor $rtf1 on 1 thread, $rtf2 on $threads (below 1: faster than real time)."
echo
echo "Raw outputs: $log"
