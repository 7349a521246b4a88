use burn::prelude::Device;

use crate::TensorError;

/// Compute device selected at run time (`--device`).
///
/// `flex` is the CPU default: pure Rust, SIMD and rayon; measured fastest on CPU (docs/benchmarks.md).
/// `wgpu` is compiled in only with the `wgpu` cargo feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    #[default]
    Flex,
    #[cfg(feature = "wgpu")]
    Wgpu,
    /// The deprecated ndarray backend, kept only to re-measure the backend choice.
    #[cfg(feature = "ndarray")]
    NdArray,
}

impl DeviceChoice {
    pub const NAMES: &'static [&'static str] = &[
        "flex",
        #[cfg(feature = "wgpu")]
        "wgpu",
        #[cfg(feature = "ndarray")]
        "ndarray",
    ];

    pub fn device(self) -> Device {
        match self {
            Self::Flex => Device::flex(),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Device::wgpu(burn::prelude::DeviceKind::DefaultDevice),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Self::NdArray => Device::ndarray(),
        }
    }
}

impl std::str::FromStr for DeviceChoice {
    type Err = TensorError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "flex" | "cpu" => Ok(Self::Flex),
            #[cfg(feature = "wgpu")]
            "wgpu" | "gpu" => Ok(Self::Wgpu),
            #[cfg(feature = "ndarray")]
            "ndarray" => Ok(Self::NdArray),
            other => Err(TensorError::UnknownDevice(
                other.into(),
                Self::NAMES.join(", "),
            )),
        }
    }
}
