//! Frame-rate alignment: wav2vec 2.0's 50 Hz features resampled along time to the animation's
//! frames by linear interpolation, as torch's `F.interpolate` does.

use facetalk_tensor::HostTensor;

/// Where output frame `j` of `n_out` reads the `t_in` input frames under linear interpolation
/// with `align_corners = true` (torch `F.interpolate`, mode "linear"): a fractional input frame,
/// both end frames kept.
pub fn interpolated_position(j: usize, t_in: usize, n_out: usize) -> f64 {
    if n_out > 1 {
        j as f64 * (t_in - 1) as f64 / (n_out - 1) as f64
    } else {
        0.0
    }
}

/// The two input frames output frame `j` mixes and the weight of the second.
pub fn interpolation_taps(j: usize, t_in: usize, n_out: usize) -> (usize, usize, f32) {
    let pos = interpolated_position(j, t_in, n_out);
    let i0 = (pos.floor() as usize).min(t_in - 1);
    let i1 = (i0 + 1).min(t_in - 1);
    (i0, i1, (pos - i0 as f64) as f32)
}

/// Linear interpolation along time with `align_corners = true`: [T_in, C] -> [n_out, C].
pub fn interpolate_frames(features: &HostTensor, n_out: usize) -> HostTensor {
    let t_in = features.shape[0];
    let positions: Vec<f64> = (0..n_out)
        .map(|j| interpolated_position(j, t_in, n_out))
        .collect();
    interpolate_at(features, &positions)
}

/// Rows of `features` [T_in, C] read at fractional frame `positions` (each in [0, T_in - 1]),
/// linearly between the two frames around each.
pub fn interpolate_at(features: &HostTensor, positions: &[f64]) -> HostTensor {
    let (t_in, c) = (features.shape[0], features.shape[1]);
    let mut out = Vec::with_capacity(positions.len() * c);
    for &pos in positions {
        let i0 = (pos.floor() as usize).min(t_in - 1);
        let i1 = (i0 + 1).min(t_in - 1);
        let a = (pos - i0 as f64) as f32;
        let (r0, r1) = (
            &features.data[i0 * c..(i0 + 1) * c],
            &features.data[i1 * c..(i1 + 1) * c],
        );
        out.extend(r0.iter().zip(r1).map(|(&x0, &x1)| (1.0 - a) * x0 + a * x1));
    }
    HostTensor::new(vec![positions.len(), c], out)
}
