#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod backend;
mod device;
mod error;
mod gpu;
pub mod kernels;
pub mod shader;

pub use backend::{VkTensor, Vulkan, backend_error};
pub use device::{
    CPU_DEVICE_TIMEOUT_MS, DEFAULT_TIMEOUT_MS, DEVICE_ENV, DeviceInfo, DeviceKind, Options,
    STORAGE_ENV, Storage, TIMEOUT_ENV, VALIDATION_ENV, list_devices, validation_layer_available,
};
pub use error::{Error, Result};
pub use gpu::{Buffer, Gpu, Kernel, OpTiming};
