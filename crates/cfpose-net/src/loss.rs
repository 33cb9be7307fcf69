//! The estimator and refiner losses (`reference_spec.md` §9, §10).
