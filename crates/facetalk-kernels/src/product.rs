//! The f32 matrix product under every host layer, attention and bf16 kernel: one gemm call on
//! strided views, without copying operands.

/// How a host product splits over threads (gemm's).
pub use gemm::Parallelism;

/// Panics unless `x` holds `rows` rows of `inputs` values starting `stride` apart and `out`
/// holds `rows` rows of `outputs`: what the unsafe products below rely on.
pub(crate) fn check_strided(
    (rows, stride): (usize, usize),
    (inputs, outputs): (usize, usize),
    x: &[f32],
    out: &[f32],
) {
    assert!(rows == 0 || (rows - 1) * stride + inputs <= x.len());
    assert_eq!(out.len(), rows * outputs, "[{rows}, {outputs}] out");
}

/// A matrix operand of [`product`] in memory: element (r, c) at `ptr + r * row_stride +
/// c * col_stride`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct View {
    ptr: *const f32,
    row_stride: usize,
    col_stride: usize,
}

impl View {
    /// A row-major matrix whose rows start `stride` values apart.
    pub(crate) fn rows(ptr: *const f32, stride: usize) -> Self {
        Self {
            ptr,
            row_stride: stride,
            col_stride: 1,
        }
    }

    /// The transpose of a row-major matrix whose rows start `stride` values apart (read in
    /// place: gemm takes any strides).
    pub(crate) fn transposed(ptr: *const f32, stride: usize) -> Self {
        Self {
            ptr,
            row_stride: 1,
            col_stride: stride,
        }
    }
}

/// `dst` [m, n] (rows `dst_stride` apart) = (`accumulate` ? dst : 0) + beta lhs [m, k] rhs
/// [k, n]: one gemm call.
///
/// # Safety
/// Every element the shapes and strides address lies inside the allocation its pointer
/// points into, and `dst` does not overlap `lhs` or `rhs`.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn product(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    dst_stride: usize,
    accumulate: bool,
    lhs: View,
    rhs: View,
    beta: f32,
    parallelism: Parallelism,
) {
    // SAFETY: the caller's contract.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_stride as isize,
            accumulate,
            lhs.ptr,
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.ptr,
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            if accumulate { 1.0 } else { 0.0 },
            beta,
            false,
            false,
            false,
            parallelism,
        );
    }
}
