//! Object symmetries as BOP's `models_info.json` states them, and their discretisation
//! (bop_toolkit `misc.get_symmetry_transformations`), in metres.

use serde::{Deserialize, Serialize};

use crate::pose::axis_angle;
use crate::{Pose, Vec3};

/// BOP19's discretisation step for continuous symmetries (radians of arc per unit diameter):
/// `ceil(pi / 0.01) = 315` steps per axis.
pub const BOP19_MAX_SYM_DISC_STEP: f64 = 0.01;

/// A continuous rotational symmetry about `axis` through the point `offset_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContinuousSymmetry {
    pub axis: Vec3,
    pub offset_m: Vec3,
}

/// The symmetries of one object. An object with none has both lists empty.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Symmetries {
    /// Discrete symmetry transforms (the identity is implied, not listed).
    pub discrete: Vec<Pose>,
    pub continuous: Vec<ContinuousSymmetry>,
}

impl Symmetries {
    /// True when the object has any symmetry.
    pub fn is_symmetric(&self) -> bool {
        !self.discrete.is_empty() || !self.continuous.is_empty()
    }

    /// The finite set of symmetry transforms used by MSSD/MSPD, exactly as bop_toolkit builds
    /// it: identity plus the discrete ones; for each continuous axis the rotations
    /// `i * 2pi / n` for `i = 1..n` with `n = ceil(pi / max_sym_disc_step)` (bop_toolkit's loop
    /// starts at 1, so the identity is then *not* in the set), each composed with every
    /// discrete transform.
    pub fn transformations(&self, max_sym_disc_step: f64) -> Vec<Pose> {
        let mut discrete = Vec::with_capacity(self.discrete.len() + 1);
        discrete.push(Pose::identity());
        discrete.extend(self.discrete.iter().copied());

        let mut continuous = Vec::new();
        for sym in &self.continuous {
            let count = (std::f64::consts::PI / max_sym_disc_step).ceil() as usize;
            let step = 2.0 * std::f64::consts::PI / count as f64;
            let offset = nalgebra::Vector3::from(sym.offset_m);
            for i in 1..count {
                let r = axis_angle(sym.axis, i as f64 * step);
                continuous.push(Pose::new(r, offset - r * offset));
            }
        }
        if continuous.is_empty() {
            return discrete;
        }
        let mut out = Vec::with_capacity(discrete.len() * continuous.len());
        for d in &discrete {
            for c in &continuous {
                out.push(c.compose(d));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_symmetry_is_the_identity_alone() {
        let t = Symmetries::default().transformations(BOP19_MAX_SYM_DISC_STEP);
        assert_eq!(t, vec![Pose::identity()]);
    }

    #[test]
    fn discrete_symmetry_adds_to_identity() {
        let flip = Pose::new(
            axis_angle([0.0, 0.0, 1.0], std::f64::consts::PI),
            [0.0; 3].into(),
        );
        let s = Symmetries {
            discrete: vec![flip],
            continuous: vec![],
        };
        assert_eq!(s.transformations(BOP19_MAX_SYM_DISC_STEP).len(), 2);
    }

    #[test]
    fn continuous_symmetry_count_and_offset() {
        let s = Symmetries {
            discrete: vec![],
            continuous: vec![ContinuousSymmetry {
                axis: [0.0, 0.0, 1.0],
                offset_m: [0.01, 0.0, 0.0],
            }],
        };
        let t = s.transformations(BOP19_MAX_SYM_DISC_STEP);
        // ceil(pi / 0.01) = 315 steps, the loop skips i = 0.
        assert_eq!(t.len(), 314);
        // Every transform fixes the points of the axis through the offset.
        for p in &t {
            let q = p.transform(&[0.01, 0.0, 0.3]);
            assert!(
                (q[0] - 0.01).abs() < 1e-15 && q[1].abs() < 1e-15 && (q[2] - 0.3).abs() < 1e-15
            );
        }
        // With a discrete symmetry too: every combination.
        let flip = Pose::new(
            axis_angle([1.0, 0.0, 0.0], std::f64::consts::PI),
            [0.0; 3].into(),
        );
        let s2 = Symmetries {
            discrete: vec![flip],
            ..s
        };
        assert_eq!(s2.transformations(BOP19_MAX_SYM_DISC_STEP).len(), 2 * 314);
    }
}
