//! One module per subcommand.

pub mod ablate;
pub mod args;
pub mod bench;
pub mod demo;
pub mod eval;
pub mod grasp;
pub mod import;
pub mod infer;
pub mod info;
pub mod models;
pub mod overlays;
pub mod predict;
pub mod progress;
pub mod seg;
pub mod synth;
pub mod train;

/// `--masks`: [`cfpose_net::mask_source::MaskSource`]'s parser, for clap.
pub fn parse_masks(s: &str) -> Result<cfpose_net::mask_source::MaskSource, String> {
    s.parse().map_err(|e: cfpose_net::NetError| e.to_string())
}
