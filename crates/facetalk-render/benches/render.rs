//! Preview speed: frames per second of the rasteriser at 512x512 on the parametric head's
//! meshes (128^3, fixed topology), one frame at a time and all frames in parallel (rayon).
//!
//!   cargo bench -p facetalk-render --bench render [-- --frames 48 --size 512]

use std::time::Instant;

use burn::prelude::*;
use facetalk_bench_support::{bench_arg, cpu_description};
use facetalk_mesh::{Grid, HeadMeshConfig, HeadMesher};
use facetalk_nphm::{HeadModel, ParametricHead};
use facetalk_render::{Camera, View, render, render_all};

fn main() {
    facetalk_bench_support::bench_allocator();
    let frames: usize = bench_arg("--frames", 48);
    let size: usize = bench_arg("--size", 512);
    println!("CPU: {}", cpu_description());
    let device = Device::flex();
    let head = ParametricHead::new(&device);
    let identity = head.identity(Tensor::zeros([10], &device)).unwrap();
    let config = HeadMeshConfig {
        grid: Grid {
            resolution: 128,
            ..Grid::default()
        },
        ..HeadMeshConfig::default()
    };
    let mut mesher = HeadMesher::new(&head, identity, config, &device).unwrap();
    let meshes: Vec<_> = (0..frames)
        .map(|f| {
            let t = f as f32 / frames as f32;
            let code = [
                0.5 + 0.5 * (6.3 * t).sin(),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ];
            mesher
                .frame(Tensor::from_data(
                    TensorData::new(code.to_vec(), [8]),
                    &device,
                ))
                .unwrap()
                .0
        })
        .collect();
    let camera = Camera::framing(View::Front, size, size, &meshes).unwrap();
    let started = Instant::now();
    for m in &meshes {
        std::hint::black_box(render(m, &camera));
    }
    let serial = frames as f64 / started.elapsed().as_secs_f64();
    let started = Instant::now();
    std::hint::black_box(render_all(&meshes, &camera));
    let parallel = frames as f64 / started.elapsed().as_secs_f64();
    println!(
        "{} vertices, {} triangles per frame, {size}x{size}: {serial:.1} frames/s one at a time, \
         {parallel:.1} frames/s in parallel",
        meshes[0].positions.len(),
        meshes[0].faces.len()
    );
}
