//! The one seed mixer of the workspace: SplitMix64 (Steele, Lea & Flood, "Fast splittable
//! pseudorandom number generators", OOPSLA 2014), to derive independent generator seeds from a
//! user seed and indices (scene, frame, epoch, item), so every stream is reproducible alone.

/// SplitMix64's increment (the odd integer nearest 2^64 / φ).
pub const SPLITMIX64_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// A second odd multiplier (from SplitMix64's published variants), for combining a second
/// index with the first one before [`finalise`].
pub const SPLITMIX64_GAMMA_2: u64 = 0xD1B5_4A32_D192_ED03;

/// One SplitMix64 step: adds [`SPLITMIX64_GAMMA`] to `z` and scrambles the sum with the
/// finaliser. `splitmix64(0)` is the generator's first output from state 0.
pub fn splitmix64(z: u64) -> u64 {
    finalise(z.wrapping_add(SPLITMIX64_GAMMA))
}

/// SplitMix64's finaliser alone (a bijective scramble of 64 bits), for callers that combine
/// their inputs themselves.
pub fn finalise(z: u64) -> u64 {
    let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed from several inputs, in order: `splitmix64(.. splitmix64(splitmix64(p0) ^ p1) .. ^ pn)`.
/// One input gives `splitmix64(p0)`; none gives `splitmix64(0)`.
pub fn mix(parts: &[u64]) -> u64 {
    match parts.split_first() {
        None => splitmix64(0),
        Some((&first, rest)) => rest
            .iter()
            .fold(splitmix64(first), |h, &p| splitmix64(h ^ p)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values of the mixer the crate used before this module (pinned: seeds must keep
    /// producing bit-identical data).
    #[test]
    fn pinned_values() {
        assert_eq!(splitmix64(0), 0xe220_a839_7b1d_cdaf);
        assert_eq!(splitmix64(1), 0x910a_2dec_8902_5cc1);
        assert_eq!(splitmix64(42), 0xbdd7_3226_2feb_6e95);
        assert_eq!(splitmix64(u64::MAX), 0xe4d9_7177_1b65_2c20);
        // (seed, scene, frame) as synth's generators combine them, with frame = None as MAX.
        assert_eq!(mix(&[7, 3, u64::MAX]), 0x1bd1_2fcf_e309_05d3);
        assert_eq!(mix(&[7, 3, 5]), 0xf647_de43_e60e_c467);
        // (seed, epoch) as the loader's shuffle combines them.
        assert_eq!(mix(&[2024, 9]), 0x434c_112e_6863_d7e6);
    }

    #[test]
    fn mix_is_the_nested_form() {
        for (a, b, c) in [(0, 0, 0), (1, 2, 3), (u64::MAX, 17, 1 << 40)] {
            assert_eq!(mix(&[a]), splitmix64(a));
            assert_eq!(mix(&[a, b]), splitmix64(splitmix64(a) ^ b));
            assert_eq!(
                mix(&[a, b, c]),
                splitmix64(splitmix64(splitmix64(a) ^ b) ^ c)
            );
        }
        assert_eq!(mix(&[]), splitmix64(0));
    }
}
