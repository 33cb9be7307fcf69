//! One module per subcommand.

pub mod eval;
pub mod import;
pub mod info;
pub mod synth;
