//! The denoiser's training loss (Eq. 4: the mean squared error of x0_hat, and the optional
//! velocity term of `training.velocity_weight`) and its gradient
//! with respect to every parameter, on host slices: the forward pass of [`HostDenoiser`]
//! keeping what the backward pass reads, then that backward pass written out layer by layer.
//!
//! Through Burn's autodiff the paper-size training step spent much of its time on the tape's
//! per-op work (an allocation and often a copy per op, broadcast reductions, LayerNorm and
//! attention backward as many small passes; docs/benchmarks.md). Here the batch is cut into
//! fixed groups of sequences, each group's forward and backward pass runs on one thread with
//! its own gradient, and the groups' gradients are summed in order, so the result does not
//! depend on the number of threads. Dropout masks are drawn exactly as the Burn path draws
//! them; tests hold loss and gradients equal to Burn's autodiff to float rounding.

use facetalk_kernels::attention::{Rows, RowsMut, head_attention_backward};
use facetalk_kernels::host::Parallelism;
use rayon::prelude::*;

use super::{BlockMasks, BlockTape, HostBlock, HostDenoiser, apply_mask};
use crate::DiffusionError;
use crate::model::{Dropout, MaskStream, self_attention_bias_values};

/// Sequences per group: enough rows (8 x 48 at the paper's clip length) for the weight
/// gradients' products to run near gemm's peak, few enough that a batch of 32 keeps two to
/// four threads busy.
const GROUP_SEQUENCES: usize = 8;

/// One training batch on the host, row-major: `batch` sequences of `frames` frames.
#[derive(Debug, Clone, Copy)]
pub struct TrainingBatch<'a> {
    /// Noisy codes x_t [B, N, d_exp].
    pub x_t: &'a [f32],
    /// The clean targets x0 [B, N, d_exp].
    pub x0: &'a [f32],
    /// Audio features [B, N, d_audio].
    pub audio: &'a [f32],
    /// One timestep per sequence.
    pub t: &'a [usize],
    /// false: the sequence's audio is replaced by the null condition.
    pub keep: &'a [bool],
    pub frames: usize,
    /// Weight of the mean squared error of x0_hat's frame-to-frame differences beside Eq. 4
    /// (0: Eq. 4 alone).
    pub velocity_weight: f64,
}

/// A group's share of the batch.
struct Group<'a> {
    x_t: &'a [f32],
    x0: &'a [f32],
    audio: &'a [f32],
    t: &'a [usize],
    keep: &'a [bool],
    /// The batch row of the group's first frame.
    first_row: usize,
}

/// What each squared error counts in the batch loss: one over the element count of the whole
/// batch, times the velocity weight for the velocity term.
#[derive(Debug, Clone, Copy)]
struct LossWeights {
    squared: f64,
    velocity: f64,
}

/// Buffers of a group's backward pass, reused across blocks.
struct BackwardScratch {
    d_y: Vec<f32>,
    d_ff: Vec<f32>,
    d_context: Vec<f32>,
    d_query_key_value: Vec<f32>,
    d_cross: Vec<f32>,
    d_cross_value: Vec<f32>,
    scores: Vec<f32>,
}

impl HostDenoiser {
    /// The mean squared error of x0_hat against x0 over the batch (with the velocity term at
    /// `batch.velocity_weight`), and its gradient with respect to every parameter (in this
    /// shape; [`HostDenoiser::to_params`] names them).
    /// `dropout` draws its masks in the order the Burn path does.
    pub fn loss_and_gradients(
        &self,
        batch: &TrainingBatch,
        dropout: Option<&Dropout>,
    ) -> Result<(f64, HostDenoiser), DiffusionError> {
        let (b, n) = (batch.t.len(), batch.frames);
        let width = self.expression_in.inputs();
        let audio_width = self.audio_in.inputs();
        let rows = b * n;
        if batch.keep.len() != b
            || batch.x_t.len() != rows * width
            || batch.x0.len() != rows * width
            || batch.audio.len() != rows * audio_width
            || rows == 0
        {
            return Err(DiffusionError::Shape(format!(
                "a training batch of {b} sequences of {n} frames needs x_t and x0 of \
                 {rows} x {width} values and audio of {rows} x {audio_width}, got {}, {} and \
                 {} ({} keep flags)",
                batch.x_t.len(),
                batch.x0.len(),
                batch.audio.len(),
                batch.keep.len()
            )));
        }
        // Each block's four masks over the whole batch, reserved in Burn's order of draws;
        // each group draws its rows.
        let widths = self.mask_widths();
        let masks: Vec<[Option<MaskStream>; 4]> = self
            .blocks
            .iter()
            .map(|_| widths.map(|w| dropout.and_then(|p| p.reserve(rows * w))))
            .collect();
        let bias = self_attention_bias_values(n, self.n_heads, self.alibi_period);
        let weights = LossWeights {
            squared: 1.0 / (rows * width) as f64,
            velocity: if n > 1 {
                batch.velocity_weight / (b * (n - 1) * width) as f64
            } else {
                0.0
            },
        };
        let groups: Vec<Group> = (0..b)
            .step_by(GROUP_SEQUENCES)
            .map(|first| {
                let count = GROUP_SEQUENCES.min(b - first);
                let range = |w: usize| first * n * w..(first + count) * n * w;
                Group {
                    x_t: &batch.x_t[range(width)],
                    x0: &batch.x0[range(width)],
                    audio: &batch.audio[range(audio_width)],
                    t: &batch.t[first..first + count],
                    keep: &batch.keep[first..first + count],
                    first_row: first * n,
                }
            })
            .collect();
        let results: Vec<(f64, HostDenoiser)> = groups
            .par_iter()
            .map(|group| self.group_gradients(group, &masks, &bias, n, weights))
            .collect();
        let mut results = results.into_iter();
        let (mut loss, mut gradients) = results.next().expect("at least one group");
        for (l, g) in results {
            loss += l;
            gradients.add_assign(g);
        }
        Ok((loss, gradients))
    }

    /// One group's share of the loss and of its gradient.
    fn group_gradients(
        &self,
        group: &Group,
        masks: &[[Option<MaskStream>; 4]],
        bias: &[f32],
        n: usize,
        weights: LossWeights,
    ) -> (f64, HostDenoiser) {
        let par = Parallelism::None;
        let (d, count) = (self.d_model, group.t.len());
        let rows = count * n;
        let mut grad = self.zeros_like();
        // The group's rows of every dropout mask.
        let widths = self.mask_widths();
        let masks: Vec<[Vec<f32>; 4]> = masks
            .iter()
            .map(|streams| {
                std::array::from_fn(|k| {
                    streams[k].as_ref().map_or_else(Vec::new, |stream| {
                        let mut part = vec![0.0f32; rows * widths[k]];
                        stream.part(group.first_row * widths[k], &mut part);
                        part
                    })
                })
            })
            .collect();
        let masks: Vec<BlockMasks> = masks
            .iter()
            .map(|[attention, cross, ff, ff_out]| BlockMasks {
                attention,
                cross,
                ff,
                ff_out,
            })
            .collect();

        // Forward: the audio condition and each block's cross-attention output.
        let mut condition = self.audio_in.forward_vec(group.audio, par);
        for (seq, _) in group.keep.iter().enumerate().filter(|(_, k)| !**k) {
            for row in condition[seq * n * d..(seq + 1) * n * d].chunks_exact_mut(d) {
                row.copy_from_slice(&self.null_audio);
            }
        }
        let cross_values: Vec<Vec<f32>> = self
            .blocks
            .iter()
            .map(|b| b.cross_value.forward_vec(&condition, par))
            .collect();
        let cross: Vec<Vec<f32>> = self
            .blocks
            .iter()
            .zip(&cross_values)
            .map(|(b, v)| b.cross_output.forward_vec(v, par))
            .collect();
        let time = self.time_embedding(group.t);
        let films = self.block_films(&time.mish);
        let mut h = self.expression_in.forward_vec(group.x_t, par);
        let mut block_inputs = Vec::with_capacity(self.blocks.len());
        let mut tapes = Vec::with_capacity(self.blocks.len());
        let mut scores = Vec::new();
        for (i, block) in self.blocks.iter().enumerate() {
            block_inputs.push(h.clone());
            let mut tape = BlockTape::new(self, count, n, true);
            self.block_forward(
                block,
                &mut h,
                &cross[i],
                &films[i],
                bias,
                n,
                &mut tape,
                Some(&masks[i]),
                &mut scores,
                par,
            );
            tapes.push(tape);
        }
        let x0_hat = self.expression_out.forward_vec(&h, par);
        let error: Vec<f32> = x0_hat.iter().zip(group.x0).map(|(a, b)| a - b).collect();
        let squared: f64 = error.iter().map(|&e| (e * e) as f64).sum();
        let mut loss = squared * weights.squared;
        let mut d_x0_hat: Vec<f32> = error
            .iter()
            .map(|&e| (2.0 * weights.squared) as f32 * e)
            .collect();
        if weights.velocity > 0.0 {
            // Frame f's velocity error Δe_f = e_f - e_(f-1) within each sequence.
            let width = self.expression_in.inputs();
            let g = (2.0 * weights.velocity) as f32;
            let mut squared_velocity = 0.0f64;
            for seq in 0..count {
                for f in (seq * n + 1)..(seq + 1) * n {
                    for c in 0..width {
                        let (i, j) = (f * width + c, (f - 1) * width + c);
                        let dv = error[i] - error[j];
                        squared_velocity += (dv * dv) as f64;
                        d_x0_hat[i] += g * dv;
                        d_x0_hat[j] -= g * dv;
                    }
                }
            }
            loss += squared_velocity * weights.velocity;
        }

        // Backward, from the output to the inputs.
        let mut dh = vec![0.0f32; rows * d];
        self.expression_out.backward(
            &h,
            &d_x0_hat,
            &mut grad.expression_out,
            Some((&mut dh, false)),
            par,
        );
        let mut s = BackwardScratch {
            d_y: vec![0.0; rows * d],
            d_ff: vec![0.0; rows * self.ff_width()],
            d_context: vec![0.0; rows * d],
            d_query_key_value: vec![0.0; rows * 3 * d],
            d_cross: vec![0.0; rows * d],
            d_cross_value: vec![0.0; rows * d],
            scores: Vec::new(),
        };
        let mut d_films: Vec<[Vec<f32>; 3]> = self
            .blocks
            .iter()
            .map(|_| std::array::from_fn(|_| vec![0.0; count * 2 * d]))
            .collect();
        let mut d_condition = vec![0.0f32; rows * d];
        for i in (0..self.blocks.len()).rev() {
            let (block, block_grad) = (&self.blocks[i], &mut grad.blocks[i]);
            self.block_backward(
                block,
                block_grad,
                &block_inputs[i],
                &tapes[i],
                &masks[i],
                &films[i],
                &mut d_films[i],
                &mut dh,
                n,
                &mut s,
            );
            block.cross_output.backward(
                &cross_values[i],
                &s.d_cross,
                &mut block_grad.cross_output,
                Some((&mut s.d_cross_value, false)),
                par,
            );
            block.cross_value.backward(
                &condition,
                &s.d_cross_value,
                &mut block_grad.cross_value,
                Some((&mut d_condition, true)),
                par,
            );
        }
        self.expression_in
            .backward(group.x_t, &dh, &mut grad.expression_in, None, par);

        // The timestep path: every FiLM reads Mish(temb).
        let mut d_mish = vec![0.0f32; count * d];
        for ((block, block_grad), d_films) in self.blocks.iter().zip(&mut grad.blocks).zip(&d_films)
        {
            let films = [
                (&block.film_self, &mut block_grad.film_self),
                (&block.film_cross, &mut block_grad.film_cross),
                (&block.film_ff, &mut block_grad.film_ff),
            ];
            for ((layer, layer_grad), d_film) in films.into_iter().zip(d_films) {
                layer.backward(
                    &time.mish,
                    d_film,
                    layer_grad,
                    Some((&mut d_mish, true)),
                    par,
                );
            }
        }
        let d_temb: Vec<f32> = d_mish
            .iter()
            .zip(&time.temb)
            .map(|(g, &x)| g * mish_slope(x))
            .collect();
        let mut d_activated = vec![0.0f32; count * d];
        self.time_mlp_2.backward(
            &time.activated,
            &d_temb,
            &mut grad.time_mlp_2,
            Some((&mut d_activated, false)),
            par,
        );
        let d_hidden: Vec<f32> = d_activated
            .iter()
            .zip(&time.hidden)
            .map(|(g, &x)| g * silu_slope(x))
            .collect();
        self.time_mlp_1
            .backward(&time.encoding, &d_hidden, &mut grad.time_mlp_1, None, par);

        // The condition: the null vector where the audio was dropped, audio_in elsewhere.
        for (seq, _) in group.keep.iter().enumerate().filter(|(_, k)| !**k) {
            for row in d_condition[seq * n * d..(seq + 1) * n * d].chunks_exact_mut(d) {
                grad.null_audio
                    .iter_mut()
                    .zip(row.iter_mut())
                    .for_each(|(g, r)| *g += std::mem::take(r));
            }
        }
        self.audio_in
            .backward(group.audio, &d_condition, &mut grad.audio_in, None, par);
        (loss, grad)
    }

    /// One block's backward pass: `dh` holds the gradient at the block's output and leaves
    /// with the gradient at its input `h_in`; the gradient at its cross-attention output is
    /// left in `s.d_cross` and at its FiLM parameters added to `d_films`.
    #[allow(clippy::too_many_arguments)]
    fn block_backward(
        &self,
        block: &HostBlock,
        grad: &mut HostBlock,
        h_in: &[f32],
        tape: &BlockTape,
        masks: &BlockMasks,
        films: &[Vec<f32>; 3],
        d_films: &mut [Vec<f32>; 3],
        dh: &mut [f32],
        n: usize,
        s: &mut BackwardScratch,
    ) {
        let (par, d) = (Parallelism::None, self.d_model);
        // h_out = h_mid + FiLM_3(Dropout(outer(Dropout(GELU(inner(LN_ff(h_mid)))))))
        film_backward(
            dh,
            &tape.ff_out,
            &films[2],
            &mut d_films[2],
            &mut s.d_y,
            n,
            d,
        );
        apply_mask(&mut s.d_y, masks.ff_out);
        let outer = (&block.ff_outer, &mut grad.ff_outer);
        outer
            .0
            .backward(&tape.ff, &s.d_y, outer.1, Some((&mut s.d_ff, false)), par);
        apply_mask(&mut s.d_ff, masks.ff);
        s.d_ff
            .iter_mut()
            .zip(&tape.slope)
            .for_each(|(g, k)| *g *= k);
        let inner = (&block.ff_inner, &mut grad.ff_inner);
        inner
            .0
            .backward(&tape.y_ff, &s.d_ff, inner.1, Some((&mut s.d_y, false)), par);
        block
            .norm_ff
            .backward(&tape.h_mid, &s.d_y, &mut grad.norm_ff, dh);
        // h_mid = h_1 + FiLM_2(Dropout(cross)), h_1 = h_in + FiLM_1(Dropout(attention))
        film_backward(
            dh,
            &tape.cross,
            &films[1],
            &mut d_films[1],
            &mut s.d_cross,
            n,
            d,
        );
        apply_mask(&mut s.d_cross, masks.cross);
        film_backward(
            dh,
            &tape.attention,
            &films[0],
            &mut d_films[0],
            &mut s.d_y,
            n,
            d,
        );
        apply_mask(&mut s.d_y, masks.attention);
        let output = (&block.attention_output, &mut grad.attention_output);
        output.0.backward(
            &tape.context,
            &s.d_y,
            output.1,
            Some((&mut s.d_context, false)),
            par,
        );
        self.self_attention_backward(tape, n, s);
        let qkv = (&block.query_key_value, &mut grad.query_key_value);
        qkv.0.backward(
            &tape.y_self,
            &s.d_query_key_value,
            qkv.1,
            Some((&mut s.d_y, false)),
            par,
        );
        block
            .norm_self
            .backward(h_in, &s.d_y, &mut grad.norm_self, dh);
    }

    /// `s.d_query_key_value` [count, N, 3d] from `s.d_context`, head by head.
    fn self_attention_backward(&self, tape: &BlockTape, n: usize, s: &mut BackwardScratch) {
        let (d, heads) = (self.d_model, self.n_heads);
        let dh = d / heads;
        let count = tape.context.len() / (n * d);
        for seq in 0..count {
            let qkv = &tape.query_key_value[seq * n * 3 * d..(seq + 1) * n * 3 * d];
            let d_context = &s.d_context[seq * n * d..(seq + 1) * n * d];
            let d_qkv = &mut s.d_query_key_value[seq * n * 3 * d..(seq + 1) * n * 3 * d];
            for head in 0..heads {
                let columns = |offset: usize| Rows::new(&qkv[offset + head * dh..], n, dh, 3 * d);
                let pair = seq * heads + head;
                let column = head * dh;
                head_attention_backward(
                    columns(0),
                    columns(d),
                    columns(2 * d),
                    &tape.probabilities[pair * n * n..(pair + 1) * n * n],
                    Rows::new(&d_context[column..], n, dh, d),
                    &mut s.scores,
                    RowsMut::new(d_qkv, n, 3 * d, 3 * d),
                    [column, d + column, 2 * d + column],
                );
            }
        }
    }
}

/// The backward pass of `h += (1 + gamma) y + beta` (per sequence of `n` rows): `dy` gets
/// dh (1 + gamma), `d_film` [count, 2d] accumulates dgamma = sum dh y and dbeta = sum dh.
fn film_backward(
    dh: &[f32],
    y: &[f32],
    film: &[f32],
    d_film: &mut [f32],
    dy: &mut [f32],
    n: usize,
    d: usize,
) {
    for (seq, d_film) in d_film.chunks_exact_mut(2 * d).enumerate() {
        let gamma = &film[seq * 2 * d..seq * 2 * d + d];
        let (d_gamma, d_beta) = d_film.split_at_mut(d);
        let range = seq * n * d..(seq + 1) * n * d;
        for ((dh, y), dy) in dh[range.clone()]
            .chunks_exact(d)
            .zip(y[range.clone()].chunks_exact(d))
            .zip(dy[range].chunks_exact_mut(d))
        {
            for j in 0..d {
                dy[j] = dh[j] * (gamma[j] + 1.0);
                d_gamma[j] += dh[j] * y[j];
                d_beta[j] += dh[j];
            }
        }
    }
}

/// d/dx x sigmoid(x) = sigmoid(x) (1 + x (1 - sigmoid(x))).
fn silu_slope(x: f32) -> f32 {
    let sigmoid = 1.0 / (1.0 + (-x).exp());
    sigmoid * (1.0 + x * (1.0 - sigmoid))
}

/// d/dx x tanh(softplus(x)) = tanh(sp) + x (1 - tanh(sp)^2) sigmoid(x).
fn mish_slope(x: f32) -> f32 {
    let tanh = x.exp().ln_1p().tanh();
    let sigmoid = 1.0 / (1.0 + (-x).exp());
    tanh + x * (1.0 - tanh * tanh) * sigmoid
}

#[cfg(test)]
mod tests {
    use burn::prelude::*;
    use facetalk_optim::{assign_params, named_grads};

    use super::*;
    use crate::config::DenoiserConfig;
    use crate::host::tests::{random_params, small_config};

    fn config() -> DenoiserConfig {
        small_config(0.2)
    }

    #[test]
    fn parameters_round_trip_through_the_host_layout() {
        let params = random_params(&config(), 3, 0.3);
        let host = HostDenoiser::from_params(&params, &config()).unwrap();
        assert_eq!(host.to_params(), params);
        let mut missing = params.clone();
        missing.remove("blocks.1.feed_forward.inner.bias");
        let err = HostDenoiser::from_params(&missing, &config()).unwrap_err();
        assert!(
            err.to_string().contains("blocks.1.feed_forward.inner.bias"),
            "{err}"
        );
    }

    /// Loss and every gradient against Burn's autodiff of the same batch: dropout on (the
    /// same masks), some sequences on the null condition, ten sequences (groups of eight and
    /// two), Eq. 4 alone and with the velocity term; and the same bits on one, two and three
    /// threads.
    #[test]
    fn host_gradients_equal_burns_autodiff() {
        for velocity_weight in [0.0, 0.5] {
            host_gradients_equal_burns_autodiff_at(velocity_weight);
        }
    }

    fn host_gradients_equal_burns_autodiff_at(velocity_weight: f64) {
        let config = config();
        let params = random_params(&config, 9, 0.3);
        let device = Device::flex().autodiff();
        let model = assign_params(config.init(&device), &params).unwrap();
        let (b, n) = (10, 9);
        let mut rng = facetalk_tensor::SeededRng::new(4);
        let x_t = rng.normal_vec(b * n * 7, 1.0);
        let x0 = rng.normal_vec(b * n * 7, 1.0);
        let audio = rng.normal_vec(b * n * 5, 1.0);
        let t: Vec<usize> = (0..b).map(|i| i * 97 % 1000).collect();
        let keep: Vec<bool> = (0..b).map(|i| i % 3 != 1).collect();

        let tensor = |v: &[f32], w: usize| {
            Tensor::<3>::from_data(TensorData::new(v.to_vec(), [b, n, w]), &device)
        };
        let context = model.audio_context(tensor(&audio, 5), &keep);
        let dropout = Dropout::new(config.dropout, 77);
        let x0_hat = model
            .denoise_with_dropout(tensor(&x_t, 7), &t, &context, Some(&dropout))
            .unwrap();
        let loss = crate::train::x0_loss(x0_hat, tensor(&x0, 7), velocity_weight);
        let expected_loss = loss.clone().into_scalar::<f32>() as f64;
        let expected = named_grads(&model, &loss.backward());

        let host = HostDenoiser::from_params(&params, &config).unwrap();
        let batch = TrainingBatch {
            x_t: &x_t,
            x0: &x0,
            audio: &audio,
            t: &t,
            keep: &keep,
            frames: n,
            velocity_weight,
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let (loss, grads) = pool
                .install(|| {
                    let dropout = Dropout::new(config.dropout, 77);
                    host.loss_and_gradients(&batch, Some(&dropout))
                })
                .unwrap();
            (loss, grads.to_params())
        };
        let (loss, ours) = run(1);
        assert!(
            (loss - expected_loss).abs() < 1e-5 * expected_loss,
            "loss {loss} against {expected_loss} (velocity weight {velocity_weight})"
        );
        assert_eq!(
            ours.keys().collect::<Vec<_>>(),
            expected.keys().collect::<Vec<_>>()
        );
        for (name, e) in &expected {
            let o = &ours[name];
            assert_eq!(o.shape, e.shape, "{name}");
            let scale = e.data.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let max = o
                .data
                .iter()
                .zip(&e.data)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                max <= 1e-4 * scale.max(1e-3),
                "{name}: max difference {max:e} (gradient up to {scale:e}, velocity weight \
                 {velocity_weight})"
            );
        }
        for threads in [2, 3] {
            assert_eq!(run(threads), (loss, ours.clone()), "{threads} threads");
        }
        let short = TrainingBatch {
            x0: &x0[1..],
            ..batch
        };
        assert!(matches!(
            host.loss_and_gradients(&short, None),
            Err(DiffusionError::Shape(_))
        ));
    }
}
