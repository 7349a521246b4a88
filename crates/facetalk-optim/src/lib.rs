//! Training state on the host. A module's float parameters by path (`named`), and Adam with
//! PyTorch's update rule plus an EMA (`adam`), over plain host tensors: a checkpoint of a
//! training run is a safetensors file, and a resumed run continues exactly.

pub mod adam;
pub mod named;

pub use adam::{Adam, ema_update, zeros_like};
pub use named::{assign_params, named_grads, named_params};
