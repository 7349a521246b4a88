#!/usr/bin/env bash
# Correspondence tracking against per-frame marching cubes on a backward head model
# (docs/meshing.md, "Correspondence tracking"):
#   1. per-frame marching cubes at TRUTH_RESOLUTION (isosurface, every frame coarse to fine):
#      the reference surface;
#   2. today's tracked isosurfaces and correspondence tracking at RESOLUTION, on two threads and
#      on one: seconds and queries per frame (mesh.json);
#   3. each against the reference: Chamfer distance and normal consistency
#      (`facetalk evaluate --truth`);
#   4. drift: the sequence played forward and back to 240 frames with no keyframe after the
#      first, so the last frame's code is the first's: how far each vertex ends from where it
#      started.
#
# Usage: [RESOLUTION=256 TRUTH_RESOLUTION=256 FRAMES=24 VERTICES=40000 FACETALK=BINARY]
#        scripts/compare_tracking.sh NPHM_DIR SEQUENCE OUT_DIR
#   NPHM_DIR: a train-nphm output; SEQUENCE: one of its sequences (subject_NNN_seq_MMM).
#   Writes OUT_DIR/<run>/ (meshes, mesh.json, metrics.json) and OUT_DIR/summary.tsv.
set -euo pipefail
cd "$(dirname "$0")/.."
nphm=$1
seq=$2
out=$3
ft=${FACETALK:-${CARGO_TARGET_DIR:-target}/release/facetalk}
res=${RESOLUTION:-256}
truth_res=${TRUTH_RESOLUTION:-256}
frames=${FRAMES:-24}
vertices=${VERTICES:-40000}
subject=${seq%_seq_*}
id="$nphm/identities/$subject.bin"
model="$nphm/nphm.safetensors"
mkdir -p "$out"

# The first FRAMES frames, and the 240-frame ping-pong of the whole sequence.
python3 - "$nphm/sequences/$seq.safetensors" "$frames" "$out/codes.safetensors" \
  "$out/pingpong.safetensors" <<'PY'
import json, struct, sys
src, n, first, pingpong = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
raw = open(src, "rb").read()
size = struct.unpack("<Q", raw[:8])[0]
header = json.loads(raw[8:8 + size])
meta = header.get("__metadata__", {})
t = header["expression"]
assert t["dtype"] == "F32", t
frames, dim = t["shape"]
start, end = t["data_offsets"]
data = raw[8 + size + start:8 + size + end]
rows = [data[i * dim * 4:(i + 1) * dim * 4] for i in range(frames)]
def write(path, rows):
    h = {"expression": {"dtype": "F32", "shape": [len(rows), dim],
                        "data_offsets": [0, 4 * dim * len(rows)]},
         "__metadata__": {"fps": meta.get("fps", "24")}}
    b = json.dumps(h).encode()
    b += b" " * (-len(b) % 8)
    open(path, "wb").write(struct.pack("<Q", len(b)) + b + b"".join(rows))
write(first, rows[:n])
# Forward and back until 240 frames, ending on frame 0: 0 1 .. k .. 1 0.
half = 120
forth = [rows[min(i, frames - 1)] for i in range(half)]
write(pingpong, forth + forth[::-1])
PY

mesh() { # name threads extra...
  local name=$1 threads=$2
  shift 2
  RAYON_NUM_THREADS=$threads "$ft" mesh "$out/codes.safetensors" --nphm "$model" --id "$id" \
    -o "$out/$name" --ply --overwrite "$@" >/dev/null
}
mesh reference 2 --track isosurface --keyframe-every 1 --resolution "$truth_res"
mesh isosurface-2 2 --track isosurface --resolution "$res"
mesh isosurface-1 1 --track isosurface --resolution "$res"
mesh correspondence-2 2 --resolution "$res" --vertices "$vertices"
mesh correspondence-1 1 --resolution "$res" --vertices "$vertices"
RAYON_NUM_THREADS=2 "$ft" mesh "$out/pingpong.safetensors" --nphm "$model" --id "$id" \
  -o "$out/drift" --format pc2 --keyframe-every 0 --resolution "$res" --vertices "$vertices" \
  --overwrite >/dev/null

# Lengths also in voxels of the reference grid: its smallest spacing (x: 1.1 / (res - 1) NPHM
# units, 250 mm each).
voxel_mm=$(python3 -c "print(1.1 / ($truth_res - 1) * 250.0)")
summary="$out/summary.tsv"
printf 'run\tseconds_per_frame\tqueries_per_frame\tchamfer_mm\tchamfer_voxels\tmax_chamfer_mm\tnormal_consistency\tmax_abs_sdf_voxels\tmean_abs_sdf_voxels\tfailed\tflipped\tmin_angle\n' \
  >"$summary"
for run in isosurface-2 isosurface-1 correspondence-2 correspondence-1; do
  "$ft" evaluate "$out/$run" --truth "$out/reference" --nphm "$model" \
    -o "$out/$run/metrics.json" >/dev/null
  python3 - "$run" "$out/$run/mesh.json" "$out/$run/metrics.json" "$voxel_mm" >>"$summary" <<'PY'
import json, sys
m = json.load(open(sys.argv[2]))
s = json.load(open(sys.argv[3]))["truth"]["surface"]
voxel = float(sys.argv[4])
c = m.get("correspondence")
tracked = ["-"] * 5
if c:
    tracked = [f"{c['max_abs_sdf'] * 250 / voxel:.3f}", f"{c['mean_abs_sdf'] * 250 / voxel:.4f}",
               str(c["failed"]), str(c["flipped_faces"]), f"{c['min_angle_degrees']:.2f}"]
print("\t".join([sys.argv[1], f"{m['seconds_meshing'] / max(m['meshed'], 1):.3f}",
                 str(m["queries_per_frame"]), f"{s['mean_chamfer_mm']:.3f}",
                 f"{s['mean_chamfer_mm'] / voxel:.3f}", f"{s['max_chamfer_mm']:.3f}",
                 f"{s['mean_normal_consistency']:.4f}"] + tracked))
PY
done
python3 - "$out/drift" <<'PY' | tee "$out/drift.txt"
import json, math, struct, sys
d = sys.argv[1]
raw = open(f"{d}/animation.pc2", "rb").read()
points, _, _, samples = struct.unpack("<iffi", raw[16:32])
def frame(f):
    off = 32 + f * points * 12
    v = struct.unpack(f"<{points * 3}f", raw[off:off + points * 12])
    return [v[i:i + 3] for i in range(0, len(v), 3)]
a, b = frame(0), frame(samples - 1)
dist = sorted(math.dist(p, q) * 250.0 for p, q in zip(a, b))
c = json.load(open(f"{d}/mesh.json"))["correspondence"]
print(f"drift over {samples} frames, {points} vertices: max {dist[-1]:.4f} mm, "
      f"mean {sum(dist) / len(dist):.4f} mm; flipped faces {c['flipped_faces']}, "
      f"smallest angle {c['min_angle_degrees']:.2f} degrees, failed {c['failed']} "
      f"(held {c.get('held', 0)}), max |SDF| {c['max_abs_sdf'] * 250:.3f} mm")
PY
column -t "$summary"
