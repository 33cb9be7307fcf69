//! Object model points with a k-d tree built once per model, for ADD-S nearest neighbours.

use crate::kdtree::KdTree;
use crate::{GeomError, Vec3};

/// An object's evaluation points (model frame, metres) and a k-d tree over them.
///
/// The tree lives in the model frame, so it serves every pose: a nearest-neighbour query
/// against the points under pose `P` is a query of `P^-1 x` against the model points, because
/// rigid motions preserve distances. It is therefore built once per object, never per estimate.
/// [`ModelPoints::points`] are in the tree's leaf order (not the file's), which keeps the
/// queries of one evaluation spatially coherent; every metric is order-independent.
pub struct ModelPoints {
    tree: KdTree,
    diameter_m: f64,
}

impl std::fmt::Debug for ModelPoints {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelPoints")
            .field("points", &self.tree.points().len())
            .field("diameter_m", &self.diameter_m)
            .finish()
    }
}

impl ModelPoints {
    /// Builds the tree. `diameter_m` is the dataset's stated diameter (models_info); pass
    /// `None` to compute the largest point-to-point distance.
    pub fn new(points: Vec<Vec3>, diameter_m: Option<f64>) -> Result<Self, GeomError> {
        if points.is_empty() {
            return Err(GeomError::Model {
                reason: "no points".into(),
            });
        }
        if points.iter().flatten().any(|v| !v.is_finite()) {
            return Err(GeomError::NonFinite {
                what: "model points",
            });
        }
        let diameter_m = match diameter_m {
            Some(d) if d.is_finite() && d > 0.0 => d,
            Some(d) => {
                return Err(GeomError::Model {
                    reason: format!("diameter must be positive, got {d}"),
                });
            }
            None => diameter(&points),
        };
        let tree = KdTree::new(&points);
        Ok(Self { tree, diameter_m })
    }

    /// The points, model frame, metres, in the tree's leaf order.
    pub fn points(&self) -> &[Vec3] {
        self.tree.points()
    }

    /// The object diameter in metres.
    pub fn diameter_m(&self) -> f64 {
        self.diameter_m
    }

    /// Squared distance from `q` (model frame) to the nearest model point.
    #[inline]
    pub fn nearest_sq(&self, q: &Vec3) -> f64 {
        self.tree.nearest_sq(q)
    }
}

/// Largest distance between any two points (exact, O(n^2); models are a few thousand points).
pub fn diameter(points: &[Vec3]) -> f64 {
    let mut best = 0.0_f64;
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            let d = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
            best = best.max(d);
        }
    }
    best.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_are_the_input_reordered_and_queries_go_through_the_tree() {
        let pts: Vec<Vec3> = (0..300)
            .map(|i| [i as f64 * 1e-3, (i % 7) as f64 * 1e-2, 0.0])
            .collect();
        let m = ModelPoints::new(pts.clone(), None).unwrap();
        let mut a = pts.clone();
        let mut b = m.points().to_vec();
        let key = |p: &Vec3| (p[0].to_bits(), p[1].to_bits());
        a.sort_by_key(key);
        b.sort_by_key(key);
        assert_eq!(a, b);
        let q = [0.1502, 0.0101, 0.0003];
        let brute = pts
            .iter()
            .map(|p| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
            .fold(f64::INFINITY, f64::min);
        assert_eq!(m.nearest_sq(&q), brute);
    }

    #[test]
    fn diameter_and_bad_input() {
        let pts = vec![[0.0, 0.0, 0.0], [0.03, 0.04, 0.0], [0.01, 0.0, 0.0]];
        assert!((diameter(&pts) - 0.05).abs() < 1e-15);
        assert!(ModelPoints::new(vec![], None).is_err());
        assert!(ModelPoints::new(vec![[f64::NAN, 0.0, 0.0]], None).is_err());
        assert!(ModelPoints::new(pts, Some(-1.0)).is_err());
    }
}
