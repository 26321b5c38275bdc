//! Choosing where the networks run: burn's `flex` CPU backend (all cores, through rayon), or
//! CUDA when the crate is built with the `cuda` feature.

use burn::tensor::Device;

use crate::LearnError;

/// The CPU device, or GPU 0 when `gpu` is set (which needs the `cuda` feature).
///
/// ```
/// let cpu = hrapr_learn::device::select(false).unwrap();
/// assert!(!cpu.is_autodiff());
/// ```
pub fn select(gpu: bool) -> Result<Device, LearnError> {
    if !gpu {
        return Ok(Device::flex());
    }
    #[cfg(feature = "cuda")]
    {
        Ok(Device::cuda(0))
    }
    #[cfg(not(feature = "cuda"))]
    {
        Err(LearnError::Device(
            "a GPU run needs hrapr built with `--features cuda`".into(),
        ))
    }
}
