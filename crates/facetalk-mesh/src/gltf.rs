//! A mesh sequence of one topology as binary glTF 2.0 (`animation.glb`): the first frame's mesh
//! (positions, normals, triangles) with one morph target per frame (its positions minus the
//! first frame's) and an animation that keys the morph weights one-hot at each frame's time, with
//! linear interpolation, so playback at another rate blends neighbouring frames. glTF has no
//! vertex cache; morph targets keyed by an animation are what Blender's importer (as shape keys
//! with an action), three.js and Unreal play. The weights (frames^2 values) are a sparse
//! accessor holding the frames ones, so the file grows with frames x vertices, like a point
//! cache.

use std::path::Path;

use facetalk_tensor::atomic_write;
use serde_json::{Value, json};

use crate::{Mesh, MeshError};

const GLB_MAGIC: &[u8; 4] = b"glTF";
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

/// Every frame's vertex positions.
pub type FramePositions = Vec<Vec<[f32; 3]>>;

/// The binary chunk under construction and the JSON of its views and accessors.
#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    /// Appends `bytes` as a buffer view (4-byte aligned); returns its index.
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut view =
            json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() });
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(view);
        self.views.len() - 1
    }

    fn accessor(&mut self, accessor: Value) -> usize {
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }

    /// VEC3 float vertex data, with the min / max glTF requires of positions.
    fn vec3(&mut self, values: &[[f32; 3]]) -> usize {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for v in values {
            for a in 0..3 {
                lo[a] = lo[a].min(v[a]);
                hi[a] = hi[a].max(v[a]);
            }
        }
        if values.is_empty() {
            (lo, hi) = ([0.0; 3], [0.0; 3]);
        }
        let bytes: Vec<u8> = values
            .iter()
            .flatten()
            .flat_map(|c| c.to_le_bytes())
            .collect();
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        self.accessor(json!({
            "bufferView": view, "componentType": FLOAT, "count": values.len(), "type": "VEC3",
            "min": lo, "max": hi,
        }))
    }
}

/// Writes the frames `positions[f]` (each with `base`'s topology) at `fps` as `path`, atomically.
pub fn write_glb(
    path: &Path,
    base: &Mesh,
    positions: &[Vec<[f32; 3]>],
    fps: f64,
) -> Result<(), MeshError> {
    let bad = |message: String| MeshError::Read {
        path: path.into(),
        message,
    };
    let frames = positions.len();
    let first = positions
        .first()
        .ok_or_else(|| bad("no frames to write".into()))?;
    let n = base.positions.len();
    if let Some((f, p)) = positions.iter().enumerate().find(|(_, p)| p.len() != n) {
        return Err(bad(format!(
            "frame {f} has {} vertices, the topology {n}",
            p.len()
        )));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(bad(format!("frame rate {fps} is not positive")));
    }
    let mut b = Builder::default();
    let head = base.with_positions(first.clone());
    let position = b.vec3(&head.positions);
    let normal = b.vec3(&head.normals);
    let indices: Vec<u8> = head
        .faces
        .iter()
        .flatten()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    let index_view = b.view(&indices, Some(ELEMENT_ARRAY_BUFFER));
    let index = b.accessor(json!({
        "bufferView": index_view, "componentType": UNSIGNED_INT,
        "count": head.faces.len() * 3, "type": "SCALAR",
    }));
    let targets: Vec<Value> = positions
        .iter()
        .map(|p| {
            let delta: Vec<[f32; 3]> = p
                .iter()
                .zip(first)
                .map(|(q, o)| [q[0] - o[0], q[1] - o[1], q[2] - o[2]])
                .collect();
            json!({ "POSITION": b.vec3(&delta) })
        })
        .collect();

    // Keyframe f at f / fps with weight 1 on target f: frames^2 weights, stored sparse.
    let times: Vec<f32> = (0..frames).map(|f| (f as f64 / fps) as f32).collect();
    let time_bytes: Vec<u8> = times.iter().flat_map(|t| t.to_le_bytes()).collect();
    let time_view = b.view(&time_bytes, None);
    let input = b.accessor(json!({
        "bufferView": time_view, "componentType": FLOAT, "count": frames, "type": "SCALAR",
        "min": [times[0]], "max": [times[frames - 1]],
    }));
    let ones: Vec<u32> = (0..frames).map(|f| (f * frames + f) as u32).collect();
    let one_bytes: Vec<u8> = ones.iter().flat_map(|i| i.to_le_bytes()).collect();
    let ones_view = b.view(&one_bytes, None);
    let value_bytes: Vec<u8> = (0..frames).flat_map(|_| 1f32.to_le_bytes()).collect();
    let values_view = b.view(&value_bytes, None);
    let output = b.accessor(json!({
        "componentType": FLOAT, "count": frames * frames, "type": "SCALAR",
        "sparse": {
            "count": frames,
            "indices": { "bufferView": ones_view, "componentType": UNSIGNED_INT },
            "values": { "bufferView": values_view },
        },
    }));

    let names: Vec<String> = (0..frames).map(|f| format!("frame_{f:05}")).collect();
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    let document = json!({
        "asset": { "version": "2.0", "generator": concat!("facetalk ", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "name": "head", "mesh": 0 }],
        "meshes": [{
            "name": "head",
            "primitives": [{
                "attributes": { "POSITION": position, "NORMAL": normal },
                "indices": index,
                "mode": 4,
                "targets": targets,
            }],
            "weights": vec![0.0f32; frames],
            "extras": { "targetNames": names },
        }],
        "animations": [{
            "name": "speech",
            "samplers": [{ "input": input, "output": output, "interpolation": "LINEAR" }],
            "channels": [{ "sampler": 0, "target": { "node": 0, "path": "weights" } }],
        }],
        "buffers": [{ "byteLength": b.bin.len() }],
        "bufferViews": b.views,
        "accessors": b.accessors,
    });
    let mut text = document.to_string().into_bytes();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + 8 + b.bin.len();
    let total =
        u32::try_from(total).map_err(|_| bad(format!("{total} bytes exceed a GLB's 4 GiB")))?;
    atomic_write(path, |w| {
        use std::io::Write;
        w.write_all(GLB_MAGIC)?;
        w.write_all(&2u32.to_le_bytes())?;
        w.write_all(&total.to_le_bytes())?;
        w.write_all(&(text.len() as u32).to_le_bytes())?;
        w.write_all(&CHUNK_JSON.to_le_bytes())?;
        w.write_all(&text)?;
        w.write_all(&(b.bin.len() as u32).to_le_bytes())?;
        w.write_all(&CHUNK_BIN.to_le_bytes())?;
        w.write_all(&b.bin)
    })?;
    Ok(())
}

/// The length of the JSON chunk from a GLB's first 20 bytes (file header and chunk header).
fn json_chunk_length(head: &[u8]) -> Result<usize, &'static str> {
    let word = |at: usize| {
        head.get(at..at + 4)
            .map(|w| u32::from_le_bytes(w.try_into().expect("4")))
    };
    if head.get(..4) != Some(GLB_MAGIC.as_slice()) || word(4) != Some(2) {
        return Err("not a binary glTF 2.0 file");
    }
    match (word(12), word(16)) {
        (Some(len), Some(CHUNK_JSON)) => Ok(len as usize),
        (Some(_), Some(_)) => Err("the first chunk is not JSON"),
        _ => Err("truncated GLB"),
    }
}

/// Reads back an `animation.glb` this module wrote: the first frame's mesh and every frame's
/// positions (base + target).
pub fn read_glb(path: &Path) -> Result<(Mesh, FramePositions), MeshError> {
    let bad = |message: &str| MeshError::Read {
        path: path.into(),
        message: message.into(),
    };
    let bytes = std::fs::read(path).map_err(|e| MeshError::Read {
        path: path.into(),
        message: e.to_string(),
    })?;
    let word = |at: usize| -> Result<usize, MeshError> {
        bytes
            .get(at..at + 4)
            .map(|w| u32::from_le_bytes(w.try_into().expect("4")) as usize)
            .ok_or_else(|| bad("truncated GLB"))
    };
    let json_len = json_chunk_length(&bytes).map_err(bad)?;
    let json_end = 20usize
        .checked_add(json_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("truncated JSON chunk"))?;
    let doc: Value =
        serde_json::from_slice(&bytes[20..json_end]).map_err(|e| bad(&format!("JSON: {e}")))?;
    let bin_len = word(json_end)?;
    let bin = bytes
        .get(json_end + 8..)
        .and_then(|rest| rest.get(..bin_len))
        .ok_or_else(|| bad("truncated binary chunk"))?;
    let index = |v: &Value| v.as_u64().map(|i| i as usize);
    let accessor = |i: usize| -> Result<&[u8], MeshError> {
        let a = &doc["accessors"][i];
        let view = &doc["bufferViews"]
            [index(&a["bufferView"]).ok_or_else(|| bad("accessor without data"))?];
        let count = index(&a["count"]).ok_or_else(|| bad("accessor without count"))?;
        let width = match a["type"].as_str() {
            Some("VEC3") => 12,
            Some("SCALAR") => 4,
            _ => return Err(bad("unexpected accessor type")),
        };
        let outside = || bad("accessor outside the binary chunk");
        let start = index(&view["byteOffset"])
            .unwrap_or(0)
            .checked_add(index(&a["byteOffset"]).unwrap_or(0))
            .ok_or_else(outside)?;
        count
            .checked_mul(width)
            .and_then(|len| start.checked_add(len))
            .and_then(|end| bin.get(start..end))
            .ok_or_else(outside)
    };
    let floats = |raw: &[u8]| -> Vec<[f32; 3]> {
        raw.chunks_exact(12)
            .map(|c| {
                std::array::from_fn(|a| {
                    f32::from_le_bytes(c[4 * a..4 * a + 4].try_into().expect("4"))
                })
            })
            .collect()
    };
    let primitive = &doc["meshes"][0]["primitives"][0];
    let base = floats(accessor(
        index(&primitive["attributes"]["POSITION"]).ok_or_else(|| bad("no POSITION"))?,
    )?);
    let faces: Vec<[u32; 3]> =
        accessor(index(&primitive["indices"]).ok_or_else(|| bad("no indices"))?)?
            .chunks_exact(12)
            .map(|c| {
                std::array::from_fn(|k| {
                    u32::from_le_bytes(c[4 * k..4 * k + 4].try_into().expect("4"))
                })
            })
            .collect();
    if faces.iter().flatten().any(|&i| i as usize >= base.len()) {
        return Err(bad("a triangle index is out of range"));
    }
    let targets = primitive["targets"]
        .as_array()
        .ok_or_else(|| bad("no morph targets"))?;
    let frames = targets
        .iter()
        .map(|t| {
            let delta = floats(accessor(
                index(&t["POSITION"]).ok_or_else(|| bad("target without POSITION"))?,
            )?);
            if delta.len() != base.len() {
                return Err(bad("a morph target's vertex count differs from the mesh's"));
            }
            Ok(base
                .iter()
                .zip(&delta)
                .map(|(p, d)| [p[0] + d[0], p[1] + d[1], p[2] + d[2]])
                .collect())
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mesh = Mesh {
        positions: base,
        normals: Vec::new(),
        faces,
    };
    Ok((mesh, frames))
}

/// The number of frames (morph targets) of an `animation.glb`, from its JSON chunk alone.
pub fn glb_frames(path: &Path) -> Result<usize, MeshError> {
    let bad = |message: String| MeshError::Read {
        path: path.into(),
        message,
    };
    let mut file = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let mut head = [0u8; 20];
    std::io::Read::read_exact(&mut file, &mut head).map_err(|e| bad(e.to_string()))?;
    let json_len = json_chunk_length(&head).map_err(|e| bad(e.into()))?;
    let file_len = file.metadata().map_err(|e| bad(e.to_string()))?.len() as usize;
    if json_len > file_len.saturating_sub(20) {
        return Err(bad("truncated JSON chunk".into()));
    }
    let mut text = vec![0u8; json_len];
    std::io::Read::read_exact(&mut file, &mut text).map_err(|e| bad(e.to_string()))?;
    let doc: Value = serde_json::from_slice(&text).map_err(|e| bad(format!("JSON: {e}")))?;
    doc["meshes"][0]["primitives"][0]["targets"]
        .as_array()
        .map(Vec::len)
        .ok_or_else(|| bad("no morph targets".into()))
}
