#!/usr/bin/env bash
# Every speed row of docs/benchmarks.md in one run: the project's benchmarks against the PyTorch
# scripts in scripts/, alternating per workload on the same threads for three rounds (ours first
# in odd rounds, PyTorch first in even ones: on a shared VM whichever runs first after a build or
# a change of workload often runs slower, and a fixed order would charge that to one side), then
# the main job on the bundled demo on 1 and 2 threads. Prints a Markdown table with the CPU model
# and flags: each side's median over the rounds, and the median and range of the per-round
# ratios; ratios > 1 mean facetalk is faster.
#
#   scripts/bench_all.sh PYTHON [THREADS] [ROUNDS]
#
# PYTHON: an environment with torch and transformers (`pip install torch transformers`); never
# needed by the tests. Takes 15-40 minutes on a 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:?usage: scripts/bench_all.sh PYTHON [THREADS] [ROUNDS]}
threads=${2:-2}
rounds=${3:-3}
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

# One side of a workload group per function; each takes the round.
ours_wav2vec2() {
  bench wav2vec2 -- --seconds 10 --repeats 3 --precision f32,bf16 >"$log/w2v.rust.$1"
}
theirs_wav2vec2() {
  "$python" scripts/bench_wav2vec2_torch.py --seconds 10 --repeats 3 --threads "$threads" \
    --bf16 >"$log/w2v.torch.$1"
}
ours_diffusion() {
  bench diffusion -- --seconds 4 --train-steps 3 --samplers ddim-50 --forward host,bf16 \
    --repeats 3 >"$log/diff.rust.$1"
}
theirs_diffusion() {
  "$python" scripts/bench_diffusion_torch.py --seconds 4 --threads "$threads" --repeats 3 \
    >"$log/diff.torch.$1"
}
ours_nphm() {
  bench nphm -- --points 25000 --repeats 3 >"$log/nphm.rust.$1"
  bench fit -- --iterations 2 --points 5000 >"$log/fit.rust.$1"
}
theirs_nphm() {
  "$python" scripts/bench_nphm_torch.py --points 25000 --repeats 2 --threads "$threads" \
    --fit-window 10 --fit-points 5000 >"$log/nphm.torch.$1"
}
in_order() { # round, workload: ours first in odd rounds, PyTorch first in even ones
  if (($1 % 2)); then "ours_$2" "$1" && "theirs_$2" "$1"; else "theirs_$2" "$1" && "ours_$2" "$1"; fi
}
for round in $(seq 1 "$rounds"); do
  for workload in wav2vec2 diffusion nphm; do
    echo "round $round: $workload" >&2
    in_order "$round" "$workload"
  done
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
# One tracked 256^3 frame of a head with the full-size backward model at its queries (no PyTorch
# side: the original code's 126 us a query put it at ~25 s on one thread).
tracked_frame() {
  RAYON_NUM_THREADS=$1 bench mesh -- --analytic-only >"$log/mesh.$1"
  number_after "$log/mesh.$1" 'tracked 256\^3 frame of a head, full-size backward model[^:]*: '
}
echo "one tracked 256^3 frame" >&2
frame1=$(tracked_frame 1)
frame2=$(tracked_frame "$threads")

row() { # label, unit, our times (one per round), their times (the same rounds)
  awk -v label="$1" -v unit="$2" -v ours="$3" -v theirs="$4" '
    function median(a, n,   i, j, t) { # sorts a[1..n]
      for (i = 2; i <= n; i++)
        for (j = i; j > 1 && a[j - 1] > a[j]; j--) { t = a[j]; a[j] = a[j - 1]; a[j - 1] = t }
      return n % 2 ? a[(n + 1) / 2] : (a[n / 2] + a[n / 2 + 1]) / 2
    }
    BEGIN {
      n = split(ours, o, " "); split(theirs, p, " ")
      for (i = 1; i <= n; i++) {
        if (!(o[i] + 0 > 0 && p[i] + 0 > 0)) { printf "| %s | ? | ? | ? |\n", label; exit }
        r[i] = p[i] / o[i]
        lo = (i == 1 || r[i] < lo) ? r[i] : lo; hi = (i == 1 || r[i] > hi) ? r[i] : hi
      }
      printf "| %s | %g %s | %g %s | %.2f (%.2f-%.2f) |\n", label, median(o, n), unit,
        median(p, n), unit, median(r, n), lo, hi
    }'
}
rounds_of() { # file stem, side, pattern: the number in every round's log
  local r
  for r in $(seq 1 "$rounds"); do number_after "$log/$1.$r" "$2"; done | tr '\n' ' '
}
w2v() { row "$1" s "$(rounds_of w2v.rust "$2")" "$(rounds_of w2v.torch "$3")"; }
diff_row() { row "$1" s "$(rounds_of diff.rust "$2")" "$(rounds_of diff.torch "$3")"; }
nphm_row() { row "$1" us "$(rounds_of nphm.rust "$2")" "$(rounds_of nphm.torch "$3")"; }

echo
echo "CPU: $cpu ($flags), $threads threads, $(date -u +%Y-%m-%d)"
echo
echo "| workload (median of $rounds rounds) | facetalk | PyTorch | PyTorch time / ours: median (range) |"
echo "|---|---|---|---|"
w2v "wav2vec 2.0 base, 10 s of audio" 'wav2vec2-base 10 s \([^)]*\): *' 'threads: *'
w2v "wav2vec 2.0 base, 10 s at 24 fps (conv features interpolated, as FaceTalk runs it)" \
  'at 24 fps \([^)]*\): *' 'at 24 fps \([^)]*\), [0-9]+ threads: *'
w2v "wav2vec 2.0 base, 10 s, bf16 (ours: --precision bf16; PyTorch: CPU autocast)" \
  'wav2vec2-base 10 s \([^)]*bf16 ops\): *' '10.0 s, bf16 autocast, [0-9]+ threads: *'
w2v "wav2vec 2.0 base, 10 s at 24 fps, bf16 (the same)" \
  'at 24 fps \([^)]*bf16 ops\): *' 'fps, bf16 autocast, [0-9]+ threads: *'
diff_row "diffusion training step, paper size, 32 x 48 frames" 'training \(host\): ' 'training: '
diff_row "DDIM-50, w = 2, per second of audio" 'Ddim-50 \(host\) *' '50 guided network calls: '
diff_row "DDIM-50, w = 2, bf16 (ours: --precision bf16; PyTorch: CPU autocast)" \
  'Ddim-50 \(bf16\) *' '50 guided network calls, bf16 autocast: '
nphm_row "backward NPHM posed SDF, full size, per query" \
  'backward posed SDF \(deformation \+ kNN identity\) *' 'pytorch backward posed SDF *'
nphm_row "forward NPHM deformation, per query" 'forward deformation *' \
  'pytorch forward deformation *'
nphm_row "forward NPHM identity (ours: negligible members skipped), per query" \
  'forward identity, negligible members skipped *' 'pytorch forward identity, every member *'
row "fitting iteration, full size, 10 frames x 5,000 points, forward + backward" s \
  "$(rounds_of fit.rust 'points: ')" "$(rounds_of nphm.torch 'points: ')"
echo
echo "Main job (facetalk animate examples/speech.wav on the bundled demo, 128^3, OBJ): real-time" \
  "factor $rtf1 on 1 thread, $rtf2 on $threads (below 1: faster than real time)."
echo
echo "One tracked 256^3 frame, full-size backward model at a head's queries: $frame1 s on 1" \
  "thread, $frame2 s on $threads (the original code's cost per query: ~25 s on 1)."
echo
echo "Raw outputs: $log"
