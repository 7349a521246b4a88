#!/usr/bin/env bash
# Latency and sustained throughput of `facetalk stream` on the bundled demo (docs/streaming.md):
# a recording of held-out speech streamed with --realtime at each lookahead / update setting on
# two threads and one, then the same recording repeated to 64 s and 10 minutes, piped unpaced,
# with the resident memory sampled every second. Prints the CPU and one line per run; the
# --stats JSON of each run stays in OUT_DIR.
#
# Usage: [FACETALK=BINARY] scripts/bench_stream.sh SPEECH.wav OUT_DIR
#   SPEECH.wav: e.g. the held-out clips of a `synth` dataset joined with ffmpeg's concat filter
#   (docs/streaming.md used six clips of target/demo-build/heldout, 21.4 s).
set -euo pipefail
cd "$(dirname "$0")/.."
speech=$1
out=$2
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
id=assets/demo/identity.bin
mkdir -p "$out"
lscpu | grep "Model name" || true
echo "$(nproc) cores"

summary() {
  python3 - "$1" <<'EOF'
import json, sys
d = json.load(open(sys.argv[1]))
l, u = d["latency_ms"], d["update_ms"]
print(f'{sys.argv[1]}: {d["threads"]} threads, {d["frames"]} frames in {d["seconds"]:.1f} s, '
      f'latency median {l["median"]:.0f} p95 {l["p95"]:.0f} max {l["max"]:.0f} ms, '
      f'update median {u["median"]:.0f} p95 {u["p95"]:.0f} ms, jitter at seams '
      f'{d["jitter"]["seams"]:.3f} ({d["jitter"]["seam_frames"]}) elsewhere '
      f'{d["jitter"]["elsewhere"]:.3f} ({d["jitter"]["other_frames"]})')
EOF
}

for setting in "80 160" "200 80" "200 160" "500 80"; do
  read -r lookahead update <<<"$setting"
  for threads in 2 1; do
    stats="$out/latency-$lookahead-$update-$threads.json"
    RAYON_NUM_THREADS=$threads "$ft" stream --id "$id" --input "$speech" --realtime \
      --lookahead-ms "$lookahead" --update-ms "$update" --stats "$stats" > /dev/null 2>&1
    summary "$stats"
  done
done

# Sustained: the recording repeated, piped as raw PCM as fast as the stream takes it.
for repeats in 3 28; do
  long="$out/repeated-$repeats.wav"
  ffmpeg -nostdin -loglevel error -y -stream_loop $((repeats - 1)) -i "$speech" -ar 16000 -ac 1 "$long"
  stats="$out/sustained-$repeats.json"
  ffmpeg -nostdin -loglevel error -i "$long" -f s16le -ar 16000 -ac 1 - |
    "$ft" stream --id "$id" --stats "$stats" > /dev/null 2>&1 &
  pid=$!
  rss="$out/rss-$repeats.txt"
  : > "$rss"
  while kill -0 "$pid" 2>/dev/null; do
    awk '/VmRSS/ {print $2}' "/proc/$pid/status" >> "$rss" 2>/dev/null || true
    sleep 1
  done
  wait "$pid"
  summary "$stats"
  python3 - "$rss" <<'EOF'
import sys
r = [int(x) for x in open(sys.argv[1]) if x.strip()]
if r:
    n = len(r)
    print(f'resident memory at 10 % / 50 % / end: {r[n // 10] / 1024:.1f} / '
          f'{r[n // 2] / 1024:.1f} / {r[-1] / 1024:.1f} MB')
EOF
done
