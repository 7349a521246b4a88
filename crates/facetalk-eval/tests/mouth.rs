//! The mouth opening measured on meshes of the parametric head, against its exact landmarks.

use burn::prelude::*;
use facetalk_eval::{MouthWindow, mouth_opening_mm};
use facetalk_mesh::{Grid, HeadMeshConfig, HeadMesher};
use facetalk_nphm::parametric::{JAW_OPEN, MM};
use facetalk_nphm::{HeadModel, ParametricHead};
use facetalk_test_support::{expression_code as code, parametric_identity as identity};

/// Distance between the first two landmarks (the lips' midpoints), mm.
fn gap_mm(l: &[[f32; 3]]) -> f32 {
    let d: f32 = (0..3).map(|a| (l[0][a] - l[1][a]).powi(2)).sum();
    d.sqrt() / MM
}

#[test]
fn the_mouth_opening_measured_on_meshes_follows_the_landmark_gap() {
    let dev = Device::flex();
    let head = ParametricHead::new(&dev);
    let id = identity(&head, &[0.0; 10], &dev);
    let config = HeadMeshConfig {
        grid: Grid {
            resolution: 128,
            ..Grid::default()
        },
        ..HeadMeshConfig::default()
    };
    let mut mesher = HeadMesher::new(&head, id.clone(), config, &dev).unwrap();
    assert!(
        mesher.smoothing().is_none(),
        "the parametric head is not damped"
    );
    for (jaw, press) in [(0.0, 1.0), (0.0, 0.0), (0.3, 0.0), (0.6, 0.0), (1.0, 0.0)] {
        let c = code(&[(JAW_OPEN, jaw), (1, press)], &dev);
        let exact = gap_mm(&head.landmarks(&id, c.clone()));
        let (mesh, _) = mesher.frame(c).unwrap();
        let measured = mouth_opening_mm(&mesh, &MouthWindow::new(&head.mouth().unwrap()));
        println!("jaw {jaw} press {press}: landmark gap {exact:.2} mm, measured {measured:.2} mm");
        assert!((measured - exact).abs() < 1.0, "{measured} vs {exact}");
    }
}
