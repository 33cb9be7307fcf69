//! Picking exactly N of K candidates (`reference_spec.md` §3): a uniformly random subset in
//! ascending order when K > N, cyclic "wrap" padding (c0, ..., c_{K-1}, c0, ...) when K <= N.
//! The same rule picks the model points of a sample (the reference deletes a random subset,
//! which keeps the rest in file order).

use rand::Rng;

/// Positions `0..count` of the chosen candidates, exactly `n` of them; empty when `count`
/// is 0 (the caller reports the sample as lost).
pub fn choose_indices(count: usize, n: usize, rng: &mut impl Rng) -> Vec<usize> {
    if count == 0 {
        return Vec::new();
    }
    if count > n {
        let mut chosen = rand::seq::index::sample(rng, count, n).into_vec();
        chosen.sort_unstable();
        chosen
    } else {
        (0..n).map(|i| i % count).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn wrap_pad_repeats_from_the_start() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(choose_indices(3, 8, &mut rng), vec![0, 1, 2, 0, 1, 2, 0, 1]);
        assert_eq!(choose_indices(4, 4, &mut rng), vec![0, 1, 2, 3]);
        assert_eq!(choose_indices(1, 3, &mut rng), vec![0, 0, 0]);
        assert!(choose_indices(0, 5, &mut rng).is_empty());
    }

    #[test]
    fn random_subset_is_ascending_distinct_and_exactly_n() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut seen = vec![0usize; 50];
        for _ in 0..200 {
            let c = choose_indices(50, 10, &mut rng);
            assert_eq!(c.len(), 10);
            assert!(c.windows(2).all(|w| w[0] < w[1]), "{c:?}");
            assert!(c.iter().all(|&i| i < 50));
            for i in c {
                seen[i] += 1;
            }
        }
        // Uniform: each of the 50 is expected 40 times in 200 draws of 10.
        assert!(seen.iter().all(|&k| (15..=70).contains(&k)), "{seen:?}");
    }

    #[test]
    fn same_seed_same_choice() {
        let a = choose_indices(1000, 100, &mut ChaCha8Rng::seed_from_u64(9));
        let b = choose_indices(1000, 100, &mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(a, b);
    }
}
