//! One module per subcommand.

pub mod ablate;
pub mod bench;
pub mod demo;
pub mod eval;
pub mod import;
pub mod infer;
pub mod info;
pub mod overlays;
pub mod predict;
pub mod seg;
pub mod synth;
pub mod train;
