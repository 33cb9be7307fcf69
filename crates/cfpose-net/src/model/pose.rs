//! The pose arithmetic of the networks (`reference_spec.md` §6–§8): a batch of rigid poses
//! [`BatchPose`], the refiner's correction [`RefineDelta`], and [`quaternion_to_matrix`].
//! The estimator predicts (w, x, y, z) quaternions and translations per point; the refiner
//! predicts one delta per sample, right-multiplied onto the current estimate.

use tch::{Kind, Tensor};

/// Quaternion components per point (w, x, y, z).
pub const QUAT_DIM: i64 = 4;
/// Translation components per point.
pub const TRANS_DIM: i64 = 3;
/// Point coordinates.
pub const POINT_DIM: i64 = 3;

/// A batch of poses x_cam = R x_obj + t: `rot` [B, 3, 3], `trans` [B, 3] (metres).
#[derive(Debug)]
pub struct BatchPose {
    pub rot: Tensor,
    pub trans: Tensor,
}

impl BatchPose {
    /// The identity pose for B elements.
    pub fn identity(b: i64, device: tch::Device) -> Self {
        Self {
            rot: Tensor::eye(3, (Kind::Float, device))
                .unsqueeze(0)
                .repeat([b, 1, 1]), // [B, 3, 3]
            trans: Tensor::zeros([b, 3], (Kind::Float, device)),
        }
    }

    /// The same tensors, shared (no copy).
    pub fn shallow_clone(&self) -> Self {
        Self {
            rot: self.rot.shallow_clone(),
            trans: self.trans.shallow_clone(),
        }
    }

    /// Observed points [B, N, 3] expressed in this pose's frame: p' = Rᵀ (p − t).
    pub fn to_local(&self, points_cam: &Tensor) -> Tensor {
        // Row vectors: (p − t)ᵀ R = (Rᵀ (p − t))ᵀ.
        (points_cam - self.trans.unsqueeze(1)).bmm(&self.rot) // [B, N, 3]
    }

    /// This pose right-multiplied by a delta in its own frame: R·ΔR, R·Δt + t (§8.3).
    pub fn compose(&self, delta: &RefineDelta) -> Self {
        let d_rot = quaternion_to_matrix(&delta.dq); // [B, 3, 3]
        Self {
            rot: self.rot.bmm(&d_rot),
            trans: self.rot.bmm(&delta.dt.unsqueeze(2)).squeeze_dim(2) + &self.trans, // [B, 3]
        }
    }
}

/// One predicted correction: Δq (w, x, y, z; unnormalised) [B, 4] and Δt [B, 3], an absolute
/// translation in the current estimate's frame (not a per-point offset).
#[derive(Debug)]
pub struct RefineDelta {
    pub dq: Tensor,
    pub dt: Tensor,
}

/// Rotation matrices of quaternions (w, x, y, z) [B, 4], normalised first (§6) → [B, 3, 3].
pub fn quaternion_to_matrix(q: &Tensor) -> Tensor {
    let norm = q.norm_scalaropt_dim(2, [1i64].as_slice(), true);
    let q = q / norm; // [B, 4]
    let c = |i: i64| q.select(1, i);
    let (q0, q1, q2, q3) = (c(0), c(1), c(2), c(3));
    let two = |a: &Tensor, b: &Tensor| a * b * 2.0;
    let rows = [
        1.0 - (two(&q2, &q2) + two(&q3, &q3)),
        two(&q1, &q2) - two(&q0, &q3),
        two(&q0, &q2) + two(&q1, &q3),
        two(&q1, &q2) + two(&q0, &q3),
        1.0 - (two(&q1, &q1) + two(&q3, &q3)),
        two(&q2, &q3) - two(&q0, &q1),
        two(&q1, &q3) - two(&q0, &q2),
        two(&q0, &q1) + two(&q2, &q3),
        1.0 - (two(&q1, &q1) + two(&q2, &q2)),
    ];
    let b = q.size()[0];
    Tensor::stack(&rows, 1).view([b, 3, 3]) // [B, 3, 3]
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    const OPTS: (Kind, Device) = (Kind::Float, Device::Cpu);

    #[test]
    fn quaternion_matrix_matches_hand_values() {
        // 90° about z: q = (cos 45°, 0, 0, sin 45°), scaled by 3 to test the normalisation.
        let h = std::f32::consts::FRAC_1_SQRT_2 * 3.0;
        let q = Tensor::from_slice(&[h, 0.0, 0.0, h, 2.0, 0.0, 0.0, 0.0]).view([2, 4]);
        let r = quaternion_to_matrix(&q);
        let want =
            Tensor::from_slice(&[0.0f32, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]).view([1, 3, 3]);
        assert!(r.narrow(0, 0, 1).allclose(&want, 1e-6, 1e-6, false));
        assert!(
            r.narrow(0, 1, 1)
                .allclose(&Tensor::eye(3, OPTS).unsqueeze(0), 1e-6, 1e-6, false)
        );
    }

    #[test]
    fn compose_multiplies_on_the_right_and_local_points_invert() {
        let (b, n) = (1, 5);
        let pose = BatchPose {
            rot: quaternion_to_matrix(&Tensor::randn([b, 4], OPTS)),
            trans: Tensor::randn([b, 3], OPTS),
        };
        let p_obj = Tensor::randn([b, n, 3], OPTS);
        let p_cam = p_obj.bmm(&pose.rot.transpose(1, 2)) + pose.trans.unsqueeze(1);
        assert!(pose.to_local(&p_cam).allclose(&p_obj, 1e-5, 1e-5, false));
        let delta = RefineDelta {
            dq: Tensor::randn([b, 4], OPTS),
            dt: Tensor::randn([b, 3], OPTS),
        };
        let new = pose.compose(&delta);
        // T_new · x = T · (ΔT · x).
        let d_rot = quaternion_to_matrix(&delta.dq);
        let via_delta = p_obj.bmm(&d_rot.transpose(1, 2)) + delta.dt.unsqueeze(1);
        let lhs = p_obj.bmm(&new.rot.transpose(1, 2)) + new.trans.unsqueeze(1);
        let rhs = via_delta.bmm(&pose.rot.transpose(1, 2)) + pose.trans.unsqueeze(1);
        assert!(lhs.allclose(&rhs, 1e-5, 1e-5, false));
    }
}
