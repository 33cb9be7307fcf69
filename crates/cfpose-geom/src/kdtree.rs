//! An exact 3D nearest-neighbour k-d tree for object model points (ADD-S, the ADD-S loss).
//!
//! Built once per model. Points are stored reordered into leaf order, and [`crate::ModelPoints`]
//! hands out that order, so the queries of an ADD-S evaluation (the model points under a
//! relative pose) arrive spatially coherent and hit warm leaves. On 2,621-point YCB models this
//! is about 4x faster per query than kiddo 6.3's `ImmutableKdTree` (BENCHMARKS.md).

use crate::Vec3;

/// Points per leaf: small leaves suit the few-thousand-point models of pose evaluation.
const LEAF_SIZE: usize = 8;
/// Depth bound of the search stack (a balanced tree of 2^32 points is 32 deep; the median
/// split keeps depth at `log2(n / LEAF_SIZE) + 1`).
const MAX_DEPTH: usize = 64;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Node {
    /// Points `start..end` of the reordered point array.
    Leaf { start: u32, end: u32 },
    /// Left child is the next node; `right` is the index of the right child. Points with
    /// `p[dim] < value` lie left, `>= value` right (up to ties at the median, which the
    /// search handles because it only prunes on the squared plane distance).
    Split { dim: u8, value: f64, right: u32 },
}

/// The tree: points in leaf order plus a flat node array (pre-order).
#[derive(Debug, Clone, PartialEq)]
pub struct KdTree {
    points: Vec<Vec3>,
    nodes: Vec<Node>,
}

impl KdTree {
    /// Builds the tree over `points` (any order; the tree keeps its own reordered copy).
    pub fn new(points: &[Vec3]) -> Self {
        let mut pts = points.to_vec();
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF_SIZE + 1);
        build(&mut pts, 0, &mut nodes);
        Self { points: pts, nodes }
    }

    /// The points in the tree's leaf order.
    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// Squared distance from `q` to the nearest point (+inf for an empty tree).
    pub fn nearest_sq(&self, q: &Vec3) -> f64 {
        let mut best = f64::INFINITY;
        // (node, lower bound on the squared distance of anything under it)
        let mut stack = [(0u32, 0.0f64); MAX_DEPTH];
        let mut sp = 0usize;
        let mut next = if self.nodes.is_empty() {
            None
        } else {
            Some((0u32, 0.0f64))
        };
        while let Some((start, bound)) = next.take().or_else(|| {
            (sp > 0).then(|| {
                sp -= 1;
                stack[sp]
            })
        }) {
            if bound >= best {
                continue;
            }
            let mut ni = start as usize;
            loop {
                match self.nodes[ni] {
                    Node::Leaf { start, end } => {
                        for p in &self.points[start as usize..end as usize] {
                            let d = (p[0] - q[0]).powi(2)
                                + (p[1] - q[1]).powi(2)
                                + (p[2] - q[2]).powi(2);
                            if d < best {
                                best = d;
                            }
                        }
                        break;
                    }
                    Node::Split { dim, value, right } => {
                        let diff = q[dim as usize] - value;
                        let (near, far) = if diff < 0.0 {
                            (ni as u32 + 1, right)
                        } else {
                            (right, ni as u32 + 1)
                        };
                        let plane = diff * diff;
                        if plane < best {
                            if sp < MAX_DEPTH {
                                stack[sp] = (far, plane);
                                sp += 1;
                            } else {
                                // Unreachable for median-split trees; stay exact regardless.
                                return best.min(self.brute_force_sq(q));
                            }
                        }
                        ni = near as usize;
                    }
                }
            }
        }
        best
    }

    fn brute_force_sq(&self, q: &Vec3) -> f64 {
        self.points
            .iter()
            .map(|p| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
            .fold(f64::INFINITY, f64::min)
    }
}

fn build(pts: &mut [Vec3], offset: usize, nodes: &mut Vec<Node>) {
    if pts.len() <= LEAF_SIZE {
        nodes.push(Node::Leaf {
            start: offset as u32,
            end: (offset + pts.len()) as u32,
        });
        return;
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pts.iter() {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    // Split the widest extent at the median.
    let dim = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    let mid = pts.len() / 2;
    pts.select_nth_unstable_by(mid, |a, b| a[dim].total_cmp(&b[dim]));
    let value = pts[mid][dim];
    let me = nodes.len();
    nodes.push(Node::Split {
        dim: dim as u8,
        value,
        right: 0,
    });
    let (left, right) = pts.split_at_mut(mid);
    build(left, offset, nodes);
    let right_index = nodes.len() as u32;
    build(right, offset + mid, nodes);
    if let Node::Split { right, .. } = &mut nodes[me] {
        *right = right_index;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(pts: &[Vec3], q: &Vec3) -> f64 {
        pts.iter()
            .map(|p| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn exact_against_brute_force_including_ties_and_far_queries() {
        let mut pts: Vec<Vec3> = (0..1000)
            .map(|i| {
                let f = i as f64;
                [
                    (f * 0.731).sin() * 0.1,
                    (f * 1.37).cos() * 0.05,
                    (f * 0.19).sin() * 0.08,
                ]
            })
            .collect();
        // Duplicates and a flat slab of ties on one coordinate.
        pts.extend_from_slice(&pts.clone()[..50]);
        pts.extend((0..40).map(|i| [0.0, i as f64 * 0.001, 0.02]));
        let tree = KdTree::new(&pts);
        assert_eq!(tree.points().len(), pts.len());
        for j in 0..400 {
            let f = j as f64;
            let scale = if j % 10 == 0 { 5.0 } else { 0.12 };
            let q = [
                (f * 0.5).cos() * scale,
                (f * 0.3).sin() * 0.07,
                (f * 0.11).cos() * 0.1,
            ];
            assert_eq!(tree.nearest_sq(&q), brute(&pts, &q), "query {j}");
        }
        for p in &pts {
            assert_eq!(tree.nearest_sq(p), 0.0);
        }
    }

    #[test]
    fn tiny_and_empty_trees() {
        assert_eq!(KdTree::new(&[]).nearest_sq(&[0.0; 3]), f64::INFINITY);
        let t = KdTree::new(&[[1.0, 2.0, 2.0]]);
        assert_eq!(t.nearest_sq(&[0.0; 3]), 9.0);
    }
}
