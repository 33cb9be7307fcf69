//! PLY meshes, read and written by hand: ASCII, binary little-endian and binary big-endian
//! 1.0. BOP ships the first two (`models/` ASCII with normals and RGBA, `models_eval/` binary
//! xyz); big-endian files come from older scanners and tools.
//!
//! The reader takes any scalar type (`char`..`double` and the `int8`..`float64` aliases),
//! list properties with any count and item types, and skips unknown elements and properties
//! in every encoding. Header counts are never trusted for allocation beyond what the
//! remaining bytes can hold, so a hostile header cannot exhaust memory (`fuzz/` checks this).
//!
//! Coordinates are converted from the caller-stated [`LengthUnit`](super::LengthUnit) to
//! metres at load and back at write.
//!
//! The parts, in reading order: `header` (the text header: format, elements, property
//! types), `body` (values of the body in each encoding, one at a time), `read` (the mesh
//! from header and body: vertex layout, faces), `write` (the encoder).

mod body;
mod header;
mod read;
mod write;

pub use read::{load_ply, parse_ply};
pub use write::{PlyEncoding, write_ply, write_ply_textured};
