//! What is global to the process in libtorch (tch): device selection, threads, seeding, the
//! inference precision and what the linked libtorch can do. The models use tch's tensors and
//! layers directly; the process-wide settings are made here, once, by the binary and trainers.

use std::fmt;
use std::str::FromStr;

use crate::{NetError, Result};

/// A device as the command line names it: `cpu`, `cuda` (device 0) or `cuda:N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceSpec {
    #[default]
    Cpu,
    Cuda(usize),
}

impl FromStr for DeviceSpec {
    type Err = NetError;

    fn from_str(s: &str) -> Result<Self> {
        let lower = s.trim().to_ascii_lowercase();
        let err = |reason: &str| NetError::Device {
            given: s.to_string(),
            reason: reason.into(),
        };
        match lower.as_str() {
            "cpu" => Ok(Self::Cpu),
            "cuda" | "gpu" => Ok(Self::Cuda(0)),
            other => match other.strip_prefix("cuda:") {
                Some(n) => n
                    .parse()
                    .map(Self::Cuda)
                    .map_err(|_| err("expected cpu, cuda or cuda:N with N a device index")),
                None => Err(err("expected cpu, cuda or cuda:N")),
            },
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => write!(f, "cpu"),
            Self::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl DeviceSpec {
    /// The tch device, checked against what the linked libtorch sees.
    pub fn to_device(self) -> Result<tch::Device> {
        match self {
            Self::Cpu => Ok(tch::Device::Cpu),
            Self::Cuda(i) => {
                let count = tch::Cuda::device_count();
                if count <= 0 {
                    return Err(NetError::Device {
                        given: self.to_string(),
                        reason: "libtorch sees no CUDA device (no GPU, a CPU-only libtorch, or a \
                                 build without `--features cuda`)"
                            .into(),
                    });
                }
                if i as i64 >= count {
                    return Err(NetError::Device {
                        given: self.to_string(),
                        reason: format!("only {count} CUDA device(s) present"),
                    });
                }
                Ok(tch::Device::Cuda(i))
            }
        }
    }
}

/// Arithmetic of inference: full f32, or CUDA autocast (convolutions and matrix products in
/// f16, reductions and the pose arithmetic in f32).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    #[default]
    F32,
    Mixed,
}

impl FromStr for Precision {
    type Err = NetError;

    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "f32" | "fp32" | "float" => Ok(Self::F32),
            "mixed" | "amp" | "f16" | "fp16" => Ok(Self::Mixed),
            _ => Err(NetError::config(
                "precision",
                format!("{s:?}: expected f32 or mixed"),
            )),
        }
    }
}

impl Precision {
    /// Checks that `device` supports this precision: mixed precision is CUDA-only (CPU
    /// autocast would run bf16 kernels that are slower than f32 on most CPUs).
    pub fn check(self, device: tch::Device) -> Result<()> {
        match (self, device) {
            (Self::Mixed, tch::Device::Cpu) => Err(NetError::config(
                "precision",
                "mixed precision needs a CUDA device (--device cuda)",
            )),
            _ => Ok(()),
        }
    }

    /// Runs `f` with this precision.
    pub fn run<T>(self, f: impl FnOnce() -> T) -> T {
        match self {
            Self::F32 => f(),
            Self::Mixed => tch::autocast(true, f),
        }
    }
}

/// What the linked libtorch provides.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EngineInfo {
    pub cuda_devices: i64,
    pub cudnn: bool,
    pub threads: i32,
}

/// Facts about the linked libtorch, for logs and `--version` style output.
pub fn engine_info() -> EngineInfo {
    EngineInfo {
        cuda_devices: tch::Cuda::device_count(),
        cudnn: tch::Cuda::cudnn_is_available(),
        threads: tch::get_num_threads(),
    }
}

/// Sets libtorch's intra-op thread count (0 keeps libtorch's default).
pub fn set_threads(threads: usize) {
    if threads > 0 {
        tch::set_num_threads(i32::try_from(threads).unwrap_or(i32::MAX));
    }
}

/// Seeds libtorch's generators (CPU and CUDA) for reproducible runs.
pub fn manual_seed(seed: u64) {
    // libtorch takes an i64 seed; the bit pattern is what matters.
    tch::manual_seed(seed as i64);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_strings_parse() {
        assert_eq!("cpu".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cpu);
        assert_eq!("CUDA".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(0));
        assert_eq!("cuda:3".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(3));
        let e = "cuda:x".parse::<DeviceSpec>().unwrap_err().to_string();
        assert!(e.contains("cuda:x") && e.contains("cuda:N"), "{e}");
        assert!("tpu".parse::<DeviceSpec>().is_err());
        assert_eq!(DeviceSpec::Cuda(2).to_string(), "cuda:2");
    }

    #[test]
    fn precision_parses_and_mixed_needs_cuda() {
        assert_eq!("f32".parse::<Precision>().unwrap(), Precision::F32);
        assert_eq!("AMP".parse::<Precision>().unwrap(), Precision::Mixed);
        assert!("bf17".parse::<Precision>().is_err());
        assert!(Precision::Mixed.check(tch::Device::Cpu).is_err());
        assert!(Precision::F32.check(tch::Device::Cpu).is_ok());
        assert_eq!(Precision::F32.run(|| 3), 3);
    }

    #[test]
    fn libtorch_is_linked_and_computes() {
        // A hand-checked product through the linked libtorch: [[1,2],[3,4]] @ [1,1] = [3,7].
        let a = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).reshape([2, 2]);
        let b = tch::Tensor::from_slice(&[1.0f32, 1.0]).reshape([2, 1]);
        let c: Vec<f32> = Vec::try_from(a.matmul(&b).flatten(0, -1)).unwrap();
        assert_eq!(c, vec![3.0, 7.0]);
        assert!(engine_info().threads >= 1);
    }

    #[test]
    fn cuda_request_is_checked() {
        match DeviceSpec::Cuda(0).to_device() {
            Ok(d) => assert!(tch::Cuda::device_count() > 0 && d == tch::Device::Cuda(0)),
            Err(e) => assert!(e.to_string().contains("no CUDA device"), "{e}"),
        }
        assert!(DeviceSpec::Cuda(1_000).to_device().is_err());
    }
}
