//! Micro-batching of inference: a batch runs in cache-friendly slices.

/// Inference runs batches in slices of at most this many samples. Measured on a 2-core
/// machine at paper widths (160×160 crops, N = 1000): per-sample time falls from B = 1 to
/// B = 4 and rises again at B = 8, where the activations no longer fit the caches
/// (BENCHMARKS.md), so a batch of 8 runs as two of 4. Results are the same either way.
pub const INFERENCE_MICRO_BATCH: i64 = 4;

/// (start, length) of the slices a batch of `b` runs in.
pub fn micro_batches(b: i64) -> impl Iterator<Item = (i64, i64)> {
    (0..b)
        .step_by(INFERENCE_MICRO_BATCH as usize)
        .map(move |s| (s, INFERENCE_MICRO_BATCH.min(b - s)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn micro_batches_cover_the_batch_in_order() {
        assert_eq!(micro_batches(0).count(), 0);
        assert_eq!(micro_batches(3).collect::<Vec<_>>(), [(0, 3)]);
        assert_eq!(
            micro_batches(9).collect::<Vec<_>>(),
            [(0, 4), (4, 4), (8, 1)]
        );
    }
}
