//! `cfpose info`: what the linked libtorch provides.

use cfpose_net::engine::engine_info;

/// Prints the engine facts.
pub fn run() -> anyhow::Result<()> {
    let info = engine_info();
    println!("cfpose {}", env!("CARGO_PKG_VERSION"));
    println!("libtorch threads: {}", info.threads);
    println!(
        "CUDA devices: {} (cuDNN: {})",
        info.cuda_devices, info.cudnn
    );
    Ok(())
}
