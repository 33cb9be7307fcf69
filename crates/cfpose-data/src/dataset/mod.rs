//! Dataset readers and writers behind the one [`crate::Dataset`] view.
