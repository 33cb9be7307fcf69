//! Pose results: BOP19 CSV and the DenseFusion YCB layout.
