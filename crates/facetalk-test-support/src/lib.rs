//! Helpers the workspace's tests share (a dev-dependency only): how far two tensors are apart,
//! codes of the parametric head by parameter, and the fuzzing of file readers ([`fuzz`]).

pub mod fuzz;

use burn::prelude::*;
use facetalk_nphm::parametric::EXPRESSION_PARAMETERS;
use facetalk_nphm::{HeadModel, IdentityState, ParametricHead};
use facetalk_tensor::HostTensor;

/// The largest absolute difference of two equally long slices.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// [`max_abs_diff`] of two tensors of one shape.
pub fn max_diff(a: &HostTensor, b: &HostTensor) -> f32 {
    assert_eq!(a.shape, b.shape);
    max_abs_diff(&a.data, &b.data)
}

/// The largest coordinate difference of two equally long point lists (mesh vertices).
pub fn max_point_diff(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    assert_eq!(a.len(), b.len(), "point counts differ");
    max_abs_diff(a.as_flattened(), b.as_flattened())
}

/// A parametric-head expression code: zero but for `(parameter, value)` pairs.
pub fn expression_code(values: &[(usize, f32)], dev: &Device) -> Tensor<1> {
    let mut v = vec![0.0f32; EXPRESSION_PARAMETERS.len()];
    for &(k, x) in values {
        v[k] = x;
    }
    Tensor::from_data(TensorData::new(v, [EXPRESSION_PARAMETERS.len()]), dev)
}

/// The parametric head's identity of parameters `params`.
pub fn parametric_identity(head: &ParametricHead, params: &[f32], dev: &Device) -> IdentityState {
    head.identity(Tensor::from_data(
        TensorData::new(params.to_vec(), [params.len()]),
        dev,
    ))
    .expect("an identity of the parametric head's length")
}
