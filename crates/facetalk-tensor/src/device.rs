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

    /// The device, started: for wgpu that finds an adapter, so a machine without one gets an
    /// error here rather than a panic at the first tensor.
    pub fn device(self) -> Result<Device, TensorError> {
        match self {
            Self::Flex => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => wgpu_device(),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Self::NdArray => Ok(Device::ndarray()),
        }
    }
}

/// The default wgpu adapter, started once per process (a started runtime cannot be started
/// again, so the outcome is kept).
#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device, TensorError> {
    static DEVICE: std::sync::OnceLock<Result<Device, String>> = std::sync::OnceLock::new();
    DEVICE
        .get_or_init(|| {
            Device::wgpu_options()
                .init()
                .map_err(|error| error.to_string())
        })
        .clone()
        .map_err(TensorError::NoAdapter)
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
