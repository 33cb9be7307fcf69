//! An exact 3D nearest-neighbour k-d tree for object model points (ADD-S, the ADD-S loss).
//!
//! Two searches: [`KdTree::nearest_sq`], the distance alone (ADD-S), and [`KdTree::nearest`] /
//! [`KdTree::nearest_each`], which also name the matched point by its index in the slice the
//! tree was built from, the lowest index among equally near points (the loss's matching).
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

/// The tree: points in leaf order, their indices in the input, and a flat node array
/// (pre-order).
#[derive(Debug, Clone, PartialEq)]
pub struct KdTree {
    points: Vec<Vec3>,
    /// `index[k]` is the input index of `points[k]`.
    index: Vec<u32>,
    nodes: Vec<Node>,
}

fn dist_sq(a: &Vec3, b: &Vec3) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

impl KdTree {
    /// Builds the tree over `points` (any order; the tree keeps its own reordered copy).
    /// Indices are `u32`: at most 2^32 points.
    pub fn new(points: &[Vec3]) -> Self {
        debug_assert!(
            u32::try_from(points.len()).is_ok(),
            "k-d tree over 2^32+ points"
        );
        let mut items: Vec<(Vec3, u32)> = points.iter().copied().zip(0u32..).collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF_SIZE + 1);
        build(&mut items, 0, &mut nodes);
        let (points, index) = items.into_iter().unzip();
        Self {
            points,
            index,
            nodes,
        }
    }

    /// The point nearest to `q`: its index in the slice the tree was built from and its
    /// squared distance, the lowest index among equally near points. `None` for an empty tree.
    pub fn nearest(&self, q: &Vec3) -> Option<(usize, f64)> {
        self.nearest_each(std::slice::from_ref(q)).next()
    }

    /// [`Self::nearest`] of every query in turn, as an iterator (nothing for an empty tree).
    /// Each search starts from the previous answer's distance, so queries in a spatially
    /// coherent order (model points under a pose) run faster; the answers do not depend on
    /// the order.
    pub fn nearest_each<'a>(&'a self, queries: &'a [Vec3]) -> NearestEach<'a> {
        NearestEach {
            tree: self,
            queries: if self.points.is_empty() { &[] } else { queries },
            pos: 0,
            stack: Vec::with_capacity(MAX_DEPTH),
        }
    }

    /// The leaf-order position of the point nearest to `q` (lowest input index on ties) and
    /// its squared distance, starting from the bound given by the point at position `seed`.
    /// Subtrees are skipped only when strictly farther than the best so far, so an equally
    /// near point of lower index is never missed. The tree must not be empty.
    fn nearest_pos(&self, q: &Vec3, seed: usize, stack: &mut Vec<(u32, f64)>) -> (usize, f64) {
        let mut best = seed;
        let mut best_d = dist_sq(&self.points[seed], q);
        stack.clear();
        stack.push((0, 0.0));
        while let Some((start, bound)) = stack.pop() {
            if bound > best_d {
                continue;
            }
            let mut ni = start as usize;
            loop {
                match self.nodes[ni] {
                    Node::Leaf { start, end } => {
                        for pos in start as usize..end as usize {
                            let d = dist_sq(&self.points[pos], q);
                            if d < best_d || (d == best_d && self.index[pos] < self.index[best]) {
                                best = pos;
                                best_d = d;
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
                        if plane <= best_d {
                            stack.push((far, plane));
                        }
                        ni = near as usize;
                    }
                }
            }
        }
        (best, best_d)
    }

    /// The `k` points nearest to `q` (fewer when the tree holds fewer), nearest first: their
    /// input indices and squared distances. Ties at the k-th distance are broken arbitrarily.
    pub fn k_nearest(&self, q: &Vec3, k: usize) -> Vec<(usize, f64)> {
        // `best` is kept sorted by distance; k is small (normal estimation), so insertion
        // into a short sorted vector beats a heap.
        let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
        if k == 0 || self.points.is_empty() {
            return Vec::new();
        }
        let bound = |best: &Vec<(f64, usize)>| {
            if best.len() < k {
                f64::INFINITY
            } else {
                best[k - 1].0
            }
        };
        let mut stack: Vec<(u32, f64)> = vec![(0, 0.0)];
        while let Some((start, lower)) = stack.pop() {
            if lower > bound(&best) {
                continue;
            }
            let mut ni = start as usize;
            loop {
                match self.nodes[ni] {
                    Node::Leaf { start, end } => {
                        for pos in start as usize..end as usize {
                            let d = dist_sq(&self.points[pos], q);
                            if d < bound(&best) {
                                let at = best.partition_point(|e| e.0 <= d);
                                best.insert(at, (d, pos));
                                best.truncate(k);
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
                        if plane <= bound(&best) {
                            stack.push((far, plane));
                        }
                        ni = near as usize;
                    }
                }
            }
        }
        best.into_iter()
            .map(|(d, pos)| (self.index[pos] as usize, d))
            .collect()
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
            .map(|p| dist_sq(p, q))
            .fold(f64::INFINITY, f64::min)
    }
}

/// The answers of [`KdTree::nearest_each`]: `(input index, squared distance)` per query.
#[derive(Debug)]
pub struct NearestEach<'a> {
    tree: &'a KdTree,
    queries: &'a [Vec3],
    /// Leaf-order position of the previous answer, the next search's starting bound.
    pos: usize,
    stack: Vec<(u32, f64)>,
}

impl Iterator for NearestEach<'_> {
    type Item = (usize, f64);

    fn next(&mut self) -> Option<Self::Item> {
        let (q, rest) = self.queries.split_first()?;
        self.queries = rest;
        let (pos, d) = self.tree.nearest_pos(q, self.pos, &mut self.stack);
        self.pos = pos;
        Some((self.tree.index[pos] as usize, d))
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.queries.len(), Some(self.queries.len()))
    }
}

impl ExactSizeIterator for NearestEach<'_> {}

/// Builds the subtree over `items` (points with their input indices), whose first item sits at
/// `offset` of the whole array.
fn build(items: &mut [(Vec3, u32)], offset: usize, nodes: &mut Vec<Node>) {
    if items.len() <= LEAF_SIZE {
        nodes.push(Node::Leaf {
            start: offset as u32,
            end: (offset + items.len()) as u32,
        });
        return;
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in items.iter() {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    // Split the widest extent at the median.
    let dim = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0[dim].total_cmp(&b.0[dim]));
    let value = items[mid].0[dim];
    let me = nodes.len();
    nodes.push(Node::Split {
        dim: dim as u8,
        value,
        right: 0,
    });
    let (left, right) = items.split_at_mut(mid);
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
    fn k_nearest_matches_a_sorted_brute_force() {
        let pts: Vec<Vec3> = (0..700)
            .map(|i| {
                let f = f64::from(i);
                [
                    (f * 0.37).sin(),
                    (f * 0.71).cos() * 0.5,
                    (f * 0.13).sin() * 2.0,
                ]
            })
            .collect();
        let tree = KdTree::new(&pts);
        for q in [[0.1, 0.2, 0.3], [5.0, -3.0, 1.0], pts[17]] {
            for k in [1, 7, 12, 700, 900] {
                let got = tree.k_nearest(&q, k);
                let mut all: Vec<f64> = pts.iter().map(|p| dist_sq(p, &q)).collect();
                all.sort_by(f64::total_cmp);
                all.truncate(k);
                assert_eq!(got.len(), all.len(), "k = {k}");
                for ((i, d), want) in got.iter().zip(&all) {
                    assert_eq!(*d, *want, "k = {k}");
                    assert_eq!(dist_sq(&pts[*i], &q), *d, "the index names the point");
                }
            }
        }
        assert!(tree.k_nearest(&[0.0; 3], 0).is_empty());
        assert!(KdTree::new(&[]).k_nearest(&[0.0; 3], 3).is_empty());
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

    /// The lowest index among the nearest points, by brute force.
    fn brute_index(pts: &[Vec3], q: &Vec3) -> (usize, f64) {
        let mut best = (0, dist_sq(&pts[0], q));
        for (i, p) in pts.iter().enumerate() {
            let d = dist_sq(p, q);
            if d < best.1 {
                best = (i, d);
            }
        }
        best
    }

    #[test]
    fn nearest_index_is_exact_and_breaks_ties_toward_the_lower_index() {
        let mut pts: Vec<Vec3> = (0..700)
            .map(|i| {
                let f = i as f64;
                [
                    (f * 0.731).sin() * 0.1,
                    (f * 1.37).cos() * 0.05,
                    (f * 0.19).sin() * 0.08,
                ]
            })
            .collect();
        // Exact duplicates (ties at distance 0 and elsewhere) and a grid of equidistant points.
        let dup: Vec<Vec3> = pts[..60].to_vec();
        pts.extend(dup);
        pts.extend((0..30).map(|i| [0.3, f64::from(i) * 0.25, 0.0]));
        let tree = KdTree::new(&pts);
        let mut queries: Vec<Vec3> = (0..500)
            .map(|j| {
                let f = j as f64;
                let scale = if j % 10 == 0 { 5.0 } else { 0.12 };
                [
                    (f * 0.5).cos() * scale,
                    (f * 0.3).sin() * 0.07,
                    (f * 0.11).cos() * 0.1,
                ]
            })
            .collect();
        queries.extend_from_slice(&pts);
        // Midpoints of the grid: two points at exactly the same distance.
        queries.extend((0..29).map(|i| [0.3, f64::from(i) * 0.25 + 0.125, 0.0]));
        let each: Vec<(usize, f64)> = tree.nearest_each(&queries).collect();
        assert_eq!(each.len(), queries.len());
        for (k, q) in queries.iter().enumerate() {
            let want = brute_index(&pts, q);
            assert_eq!(each[k], want, "query {k}");
            assert_eq!(tree.nearest(q), Some(want), "query {k}");
            assert_eq!(tree.nearest_sq(q), want.1, "query {k}");
        }
        // A duplicate answers with the first copy.
        assert_eq!(tree.nearest(&pts[700]), Some((0, 0.0)));
    }

    #[test]
    fn tiny_and_empty_trees() {
        let empty = KdTree::new(&[]);
        assert_eq!(empty.nearest_sq(&[0.0; 3]), f64::INFINITY);
        assert_eq!(empty.nearest(&[0.0; 3]), None);
        assert_eq!(empty.nearest_each(&[[0.0; 3]]).count(), 0);
        let t = KdTree::new(&[[1.0, 2.0, 2.0]]);
        assert_eq!(t.nearest_sq(&[0.0; 3]), 9.0);
        assert_eq!(t.nearest(&[0.0; 3]), Some((0, 9.0)));
        let all: Vec<_> = t.nearest_each(&[[0.0; 3], [1.0, 2.0, 3.0]]).collect();
        assert_eq!(all, [(0, 9.0), (0, 1.0)]);
    }
}
