//! Training and inference samples: one (frame, object) pair turned into the network's inputs
//! (`reference_spec.md` §3, §12).
