//! `facetalk evaluate --dataset`'s summary on hand-made metrics files: means per clip over its
//! samples, means over clips, closures pooled.

use std::path::Path;

use facetalk_eval::Summary;
use serde_json::json;

fn write(dir: &Path, clip: &str, k: usize, metrics: serde_json::Value) {
    let d = dir.join(clip);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join(format!("metrics.{k}.json")), metrics.to_string()).unwrap();
}

fn metrics(
    correlation: f32,
    closed: usize,
    jitter: f32,
    diversity: Option<f32>,
) -> serde_json::Value {
    let mut m = json!({
        "fps": 24.0, "frames": 3, "mouth_opening_mm": [0.0, 4.0, 1.0], "jitter_mm": [jitter, 0.0],
        "truth": {"mouth_opening_mm": [0.0, 5.0, 0.0], "correlation": correlation,
                  "lip_vertex_error_mm": 2.0, "jitter_mm": [0.0, 0.0]},
        "bilabial_closure": {"threshold_mm": 1.5, "bilabials": 4, "closed": closed, "fraction": 0.0},
    });
    if let Some(d) = diversity {
        m["diversity"] = json!({"all": 1.0, "mouth": d, "upper_face": 2.0 * d,
                                "mouth_relative": 0.5, "upper_face_relative": 1.0});
    }
    m
}

#[test]
fn clips_average_their_samples_and_closures_pool() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "a", 0, metrics(0.6, 3, 1.0, Some(0.2)));
    write(dir.path(), "a", 1, metrics(0.8, 4, 3.0, None));
    write(dir.path(), "b", 0, metrics(0.5, 2, 2.0, Some(0.4)));
    write(dir.path(), "b", 1, metrics(0.5, 1, 2.0, None));
    std::fs::create_dir(dir.path().join("not-a-clip")).unwrap();
    let s = Summary::read(dir.path(), None).unwrap();
    assert_eq!((s.clips, s.samples_measured), (2, 2));
    let a = &s.per_clip[0];
    assert_eq!(a.clip, "a");
    assert!((a.correlation.unwrap() - 0.7).abs() < 1e-6);
    assert_eq!((a.closed, a.bilabials), (7, 8));
    assert!((a.jitter_mm - 2.0).abs() < 1e-9);
    assert!(
        (a.diversity_upper_face.unwrap() - 0.4).abs() < 1e-6,
        "from metrics.0.json"
    );
    assert!((s.correlation.unwrap() - 0.6).abs() < 1e-6);
    assert_eq!((s.closed, s.bilabials), (10, 16));
    assert!((s.diversity_mouth.unwrap() - 0.3).abs() < 1e-6);
    assert!((s.lip_vertex_error_mm.unwrap() - 2.0).abs() < 1e-6);
    let table = s.table();
    assert!(table.contains("a | 0.700 | 7/8 | 2.00"), "{table}");
    assert!(table.contains("mean | 0.600 | 10/16 ("), "{table}");

    // A head model that names no face regions (a learned NPHM) has no diversity per region:
    // shown as "-", not as zero.
    let plain = tempfile::tempdir().unwrap();
    let mut m = metrics(0.6, 3, 1.0, None);
    m["diversity"] = json!({"all": 1.0, "all_relative": 0.5});
    write(plain.path(), "c", 0, m);
    let s = Summary::read(plain.path(), None).unwrap();
    assert_eq!(s.diversity_mouth, None);
    assert!(
        s.table()
            .contains("c | 0.600 | 3/4 | 2.00 | - | - | 1.00 | - / - |"),
        "{}",
        s.table()
    );

    // A clip with fewer samples than asked for names the missing file.
    let e = Summary::read(dir.path(), Some(3)).unwrap_err().to_string();
    assert!(e.contains("metrics.2.json"), "{e}");
}
