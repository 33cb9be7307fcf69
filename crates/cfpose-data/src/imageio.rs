//! Reading the images of a frame (RGB, 16-bit depth, masks, labels) with size and type checks.
