//! The numeric kernels of the CPU path, where Burn's generic ops leave time on the table:
//! SIMD activations (`simd_math`, `activation`), gemm products (`product`), bf16 weights
//! (`bf16`), attention forward and backward (`attention`), layers evaluated on the host
//! (`host`, `nn`), and the rule for covering a long sequence with windows (`windows`).
//!
//! Each kernel is tested against the Burn op it replaces; docs/benchmarks.md has the figures.

pub mod activation;
pub mod attention;
pub mod bf16;
pub mod host;
pub mod nn;
pub mod product;
pub mod simd_math;
pub mod windows;

pub use bf16::Precision;
pub use nn::LinearRows;
pub use windows::window_starts;
