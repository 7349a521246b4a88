//! Contact sheet of the parametric head: neutral, then each expression parameter at full
//! strength, meshed through the fixed-topology path (`cargo run --release -p facetalk-render
//! --example parametric_expressions -- OUT.png [RESOLUTION] [VIEW]`).

use burn::prelude::*;
use facetalk_mesh::{Grid, HeadMeshConfig, HeadMesher};
use facetalk_nphm::{HeadModel, ParametricHead, parametric::EXPRESSION_PARAMETERS};
use facetalk_render::{Camera, View, contact_sheet, render};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = args.get(1).map(String::as_str).unwrap_or("parametric.png");
    let resolution = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(128);
    let view = args
        .get(3)
        .and_then(|s| View::parse(s))
        .unwrap_or(View::Front);
    let device = Device::flex();
    let head = ParametricHead::new(&device);
    let identity = head.identity(Tensor::zeros([head.info().identity_dim], &device))?;
    let config = HeadMeshConfig {
        grid: Grid {
            resolution,
            ..Grid::default()
        },
        ..HeadMeshConfig::default()
    };
    let mut mesher = HeadMesher::new(&head, identity, config, &device)?;
    let n = EXPRESSION_PARAMETERS.len();
    let mut meshes = Vec::new();
    for k in 0..=n {
        let mut code = vec![0.0f32; n];
        if k > 0 {
            code[k - 1] = 1.0;
        }
        let (mesh, _) = mesher.frame(Tensor::from_data(TensorData::new(code, [n]), &device))?;
        meshes.push(mesh);
    }
    // `FACE=1` frames the face only (vertices in front of the ears).
    let face_only = std::env::var_os("FACE").is_some();
    let framed: Vec<facetalk_mesh::Mesh> = meshes
        .iter()
        .map(|m| facetalk_mesh::Mesh {
            positions: m
                .positions
                .iter()
                .copied()
                .filter(|p| !face_only || (p[2] > 0.08 && p[1] > -0.4))
                .collect(),
            ..Default::default()
        })
        .collect();
    let camera = Camera::framing(view, 300, 330, &framed)?;
    let tiles: Vec<(usize, _)> = meshes
        .iter()
        .enumerate()
        .map(|(k, m)| (k, render(m, &camera)))
        .collect();
    contact_sheet(&tiles, 3)?.write_png(std::path::Path::new(out))?;
    println!("{out}: neutral, then {}", EXPRESSION_PARAMETERS.join(", "));
    Ok(())
}
