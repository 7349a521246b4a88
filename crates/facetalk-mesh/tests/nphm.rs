//! Coarse-to-fine extraction on the small NPHM fixture models equals dense extraction.

use burn::prelude::*;
use facetalk_mesh::{Grid, NarrowBand, evaluate_dense, evaluate_narrow_band, marching_cubes};
use facetalk_nphm::{HeadModel, NphmError, Variant, load};
use facetalk_tensor::TensorFile;

#[test]
fn narrow_band_equals_dense_on_both_fixture_models() {
    let dev = Device::flex();
    for (name, id_key, ex_key) in [
        ("forward_small.safetensors", "in.z_id", "in.z_ex"),
        ("backward_small.safetensors", "in.z_geo", "in.z_exp"),
    ] {
        let path = format!(
            "{}/../../tests/fixtures/nphm/{name}",
            env!("CARGO_MANIFEST_DIR")
        );
        let model = load(&path, &dev).unwrap();
        let io = TensorFile::open(&path).unwrap();
        let id = model
            .identity(io.tensors[id_key].to_tensor(&dev).unwrap())
            .unwrap();
        let ex = model
            .expression(&id, io.tensors[ex_key].to_tensor(&dev).unwrap())
            .unwrap();
        let mut sdf = |points: &[[f32; 3]]| -> Result<Vec<f32>, NphmError> {
            let flat: Vec<f32> = points.iter().flatten().copied().collect();
            let x = Tensor::<2>::from_data(TensorData::new(flat, [points.len(), 3]), &dev);
            let s = match model.info().variant {
                Variant::Backward | Variant::Parametric => model.posed_sdf(x, &id, &ex)?,
                Variant::Forward => model.canonical_sdf(x, &id)?,
            };
            Ok(s.into_data().try_to_vec::<f32>().expect("f32"))
        };
        let grid = Grid {
            resolution: 57,
            ..Grid::default()
        };
        let dense = marching_cubes(&grid, &evaluate_dense(&grid, &mut sdf).unwrap()).unwrap();
        let (values, stats) =
            evaluate_narrow_band(&grid, &NarrowBand::default(), &mut sdf).unwrap();
        let fast = marching_cubes(&grid, &values).unwrap();
        eprintln!(
            "{name}: {} triangles; {} of {} points evaluated",
            dense.faces.len(),
            stats.evaluated,
            stats.grid_points
        );
        assert!(!dense.faces.is_empty());
        assert_eq!(fast.faces, dense.faces, "{name}: same triangles");
        let max = fast
            .positions
            .iter()
            .zip(&dense.positions)
            .flat_map(|(a, b)| (0..3).map(move |i| (a[i] - b[i]).abs()))
            .fold(0.0f32, f32::max);
        assert!(max <= 1e-6, "{name}: vertices differ by {max}");
    }
}
