//! One module per subcommand.

pub mod eval;
pub mod import;
pub mod infer;
pub mod info;
pub mod synth;
pub mod train;
