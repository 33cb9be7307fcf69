//! Turn hypotheses: the pose networks often get an object's position right and its rotation
//! a quarter or half turn wrong (a box read back to front, a mug with its handle on the other
//! side, a bottle upside down). Those errors are out of the depth ICP's reach ([`crate::icp`]
//! is local), and on a shape that is nearly the same after the turn the depth alone cannot
//! tell them apart; the object's colours can.
//!
//! [`best_turn`] tries the start pose and its turns about the model's three principal axes
//! through its centroid ([`TurnConfig::steps`] per full turn), fits each to the depth with the
//! ICP, and scores each fit by
//!
//! * the share of observed points within [`TurnConfig::inlier_m`] of the model surface, and
//! * when the model has colours ([`IcpModel::with_colours`]), how well the colours of those
//!   matched model points correlate with the observed colours: the normalised
//!   cross-correlation per channel, which a change of exposure, white balance or the image
//!   normalisation of the networks (an affine map per channel) leaves unchanged;
//!
//! * when the depth image around the object is given ([`DepthView`]), the share of the
//!   model's points that the pose puts in free space: nearer to the camera than the depth
//!   measured at their pixel by more than [`TurnConfig::free_space_m`], where the camera sees
//!   through them to something farther away ([`free_space`]). The masked points alone cannot
//!   see this: a pose whose front face lies on them fits them as well whether the rest of the
//!   model hides behind that face or sticks out over the table beside it. Points behind the
//!   measured depth (the back of the object, or parts an occluder hides) are consistent with
//!   any depth, so occlusion costs nothing;
//!
//! the score is `inliers * (1 + colour_weight * colour) * exp(-free_space_weight * free)`:
//! the colours count in proportion to the points they are compared on, so a wrong pose that
//! lines up one printed patch (a high correlation on a fifth of the points) does not outscore
//! the truth (all the points, a moderate correlation under real lighting).
//!
//! A hypothesis replaces the start only when it scores [`TurnConfig::margin`] higher, so a
//! good start is kept when the evidence is even (a plain box turned half way fits as well,
//! and so does any turn an object's symmetry maps onto itself). A round that turns is
//! followed by another from its choice ([`TurnConfig::rounds`] at most), so an error that
//! takes two turns about different axes is undone in steps. The turns are about the model's
//! centroid, which keeps the object's centre in place; when they find nothing better, one
//! round more turns about the centre of the part of the model the depth shows, which keeps
//! that part in place: a screwdriver seen by its handle alone, pointing the wrong way, is
//! turned about its handle. When the rounds end on a pose that still explains too little of
//! the depth (fewer than [`TurnConfig::global_below`] of the observed points within reach: a
//! start wrong about an axis between the principal ones, which no sequence of turns about
//! them reaches), the model is tried in rotations spread over the whole group
//! ([`TurnConfig::global_directions`] × [`TurnConfig::steps`]), screened and fitted like a
//! round's turns, and the rounds go on from the winner. Symmetric objects are worth
//! trying all the same: a can is symmetric about its axis only, and one the network put upside
//! down is an error the depth shows.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::Pose;
use crate::Vec3;
use crate::camera::DepthView;
use crate::icp::{IcpConfig, IcpModel, refine};
use crate::kdtree::KdTree;
use crate::pose::axis_angle;

/// Fewer matched points than this and a fit's colours are not compared.
const MIN_COLOUR_PAIRS: usize = 20;

/// A channel whose colours vary less than this (standard deviation, 0..255 units) over the
/// matched points carries no pattern to compare.
const MIN_CHANNEL_STD: f64 = 4.0;

/// Fewer model points than this land on measured depth and the free space is not judged.
const MIN_FREE_SPACE_POINTS: usize = 20;

/// How [`best_turn`] runs. Lengths in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnConfig {
    /// Turns per full revolution about each principal axis: 12 (the default) tries every
    /// 30° (11 hypotheses per axis, 33 besides the start), so every start error about one
    /// axis comes within 15° of a hypothesis, in the ICP's reach; 4 tries the quarter and
    /// half turns, 2 only the half turns.
    pub steps: usize,
    /// An observed point within this distance of its nearest model point is an inlier.
    pub inlier_m: f64,
    /// Weight of the colour correlation (-1..1) beside the inlier share (0..1): the score is
    /// `inliers * (1 + colour_weight * colour)`.
    pub colour_weight: f64,
    /// A model point nearer to the camera than the depth measured at its pixel by more than
    /// this lies in free space ([`free_space`]): a margin over the sensor's noise and the
    /// blur of depth edges.
    pub free_space_m: f64,
    /// Weight of the free-space share (0..1): the score is multiplied by
    /// `exp(-free_space_weight * free)`, which never reaches 0, so that hypotheses that all
    /// put much of the model in free space (a start far off, a screen's quick fit) are still
    /// ranked by how well they explain the depth. 0 ignores the depth image.
    pub free_space_weight: f64,
    /// A hypothesis must beat the start's score by this much to replace it.
    pub margin: f64,
    /// Every hypothesis is first fitted and scored on this many observed points (evenly
    /// spread over the list) with [`Self::screen_iterations`] ICP iterations...
    pub screen_points: usize,
    /// ... (see [`Self::screen_points`])...
    pub screen_iterations: usize,
    /// ... and the best this many go on to the full fit on every point.
    pub finalists: usize,
    /// Rounds at most: a round that turns is followed by another from the pose it chose, so
    /// an error that no single turn about a principal axis undoes (a half turn about one
    /// axis and a quarter turn about another, or a start the screen misjudges) is undone in
    /// steps. The rounds turn about the model's centroid; after the first that does not
    /// turn, one more turns about the centre of the part the depth shows, when that lies
    /// apart from the centroid (a screwdriver seen by its handle alone), and the search
    /// stops when that one does not turn either (or there is none). No round is taken
    /// unless it beats the current pose by [`Self::margin`], so it cannot cycle. 1 is the
    /// single round of session 16.
    pub rounds: usize,
    /// When the rounds end on a pose that explains less than this share of the observed
    /// points ([`FitScore::inliers`]), a search over the whole rotation group follows: the
    /// model turned about its centroid to [`Self::global_directions`] directions of one axis,
    /// each with [`Self::steps`] spins about it, screened, fitted and scored as a round's
    /// turns are; when it wins, the rounds go on from its choice. A right pose explains about
    /// every point, and no sequence of turns about the principal axes reaches a rotation
    /// that is wrong about an axis between them. 0 never searches.
    pub global_below: f64,
    /// Directions of the global search (a Fibonacci sphere; 32 puts every direction within
    /// about 20° of one).
    pub global_directions: usize,
}

impl Default for TurnConfig {
    fn default() -> Self {
        Self {
            steps: 12,
            inlier_m: 0.01,
            colour_weight: 1.0,
            free_space_m: 0.02,
            free_space_weight: 4.0,
            margin: 0.05,
            screen_points: 256,
            screen_iterations: 6,
            finalists: 3,
            rounds: 6,
            global_below: 0.9,
            global_directions: 32,
        }
    }
}

impl TurnConfig {
    /// Checks that every field is in range; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(2..=36).contains(&self.steps) {
            return Err(format!(
                "turns.steps must be in 2..=36 (turns per revolution), got {}",
                self.steps
            ));
        }
        if !(1..=32).contains(&self.rounds) {
            return Err(format!(
                "turns.rounds must be in 1..=32 (rounds of hypotheses at most), got {}",
                self.rounds
            ));
        }
        if !(self.global_below.is_finite() && (0.0..=1.0).contains(&self.global_below)) {
            return Err(format!(
                "turns.global_below must be a share in 0..=1, got {}",
                self.global_below
            ));
        }
        if self.global_below > 0.0 && !(1..=500).contains(&self.global_directions) {
            return Err(format!(
                "turns.global_directions must be in 1..=500, got {}",
                self.global_directions
            ));
        }
        for (name, v) in [
            ("inlier_m", self.inlier_m),
            ("colour_weight", self.colour_weight),
            ("free_space_m", self.free_space_m),
            ("free_space_weight", self.free_space_weight),
            ("margin", self.margin),
        ] {
            let positive = matches!(name, "inlier_m" | "free_space_m");
            if !v.is_finite() || v < 0.0 || (positive && v == 0.0) {
                return Err(format!(
                    "turns.{name} must be finite and {}, got {v}",
                    if positive { "positive" } else { "non-negative" }
                ));
            }
        }
        Ok(())
    }
}

/// How well a pose explains the observed points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitScore {
    /// Share of the observed points within [`TurnConfig::inlier_m`] of the model.
    pub inliers: f64,
    /// Mean normalised cross-correlation of matched model and observed colours over the
    /// channels that vary; `None` without model colours, observed colours or enough pairs.
    pub colour: Option<f64>,
    /// Share of the model's points that the pose puts in free space ([`free_space`]);
    /// `None` without a depth view or with too few points on measured depth.
    pub free: Option<f64>,
    /// `inliers * (1 + colour_weight * colour) * exp(-free_space_weight * free)` (colour and
    /// free space counted as 0 when `None`).
    pub total: f64,
}

/// What [`best_turn`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnOutcome {
    /// The chosen pose (the start when no hypothesis beat it).
    pub pose: Pose,
    /// Whether a turned hypothesis replaced the start.
    pub turned: bool,
    /// Hypotheses scored, the start included.
    pub hypotheses: usize,
    /// Rounds run, the global search counted as one ([`TurnConfig::global_below`]): at most
    /// [`TurnConfig::rounds`] before the search, and as many again after it when it wins.
    /// Without the search, the last round is the one that did not turn (about the seen part's
    /// centre, or about the centroid when there is no such centre), unless the limit stopped
    /// the search.
    pub rounds: usize,
    /// The start's score.
    pub start: FitScore,
    /// The chosen pose's score.
    pub chosen: FitScore,
}

/// The share of `model`'s points that `pose` puts more than `gap_m` nearer to the camera
/// than the depth `view` measured at their pixel: surface where the camera sees through to
/// something farther away. Points outside the window or on pixels without depth are not
/// counted; `None` when fewer than 20 are.
pub fn free_space(model: &IcpModel, view: &DepthView, pose: &Pose, gap_m: f64) -> Option<f64> {
    let (mut seen, mut through) = (0usize, 0usize);
    for q in &model.points {
        let p = pose.transform(q);
        let Some(d) = view
            .intrinsics
            .project(&p)
            .and_then(|[u, v]| view.depth_at(u, v))
        else {
            continue;
        };
        seen += 1;
        if p[2] < f64::from(d) - gap_m {
            through += 1;
        }
    }
    (seen >= MIN_FREE_SPACE_POINTS).then(|| through as f64 / seen as f64)
}

/// Scores `pose` against `observed` (camera-frame points), when given their colours
/// (`observed_rgb`, one per point, any per-channel affine scale) and the depth image around
/// them (`view`).
pub fn score(
    model: &IcpModel,
    observed: &[Vec3],
    observed_rgb: Option<&[[f32; 3]]>,
    view: Option<&DepthView>,
    pose: &Pose,
    cfg: &TurnConfig,
) -> FitScore {
    let rt = pose.r.transpose();
    let gate = cfg.inlier_m * cfg.inlier_m;
    let (mut inliers, mut valid) = (0usize, 0usize);
    // Sums per channel for the correlation: model m, observed o.
    let mut sums = [[0.0f64; 5]; 3]; // m, o, mm, oo, mo
    let mut pairs = 0usize;
    for (i, p) in observed.iter().enumerate() {
        if !p.iter().all(|c| c.is_finite()) {
            continue;
        }
        valid += 1;
        let q = rt * (Vector3::from(*p) - pose.t);
        let Some((j, d2)) = model.tree.nearest(&[q.x, q.y, q.z]) else {
            continue;
        };
        if d2 > gate {
            continue;
        }
        inliers += 1;
        if let (Some(mc), Some(oc)) = (&model.colours, observed_rgb.and_then(|o| o.get(i))) {
            pairs += 1;
            for k in 0..3 {
                let (m, o) = (f64::from(mc[j][k]), f64::from(oc[k]));
                let s = &mut sums[k];
                s[0] += m;
                s[1] += o;
                s[2] += m * m;
                s[3] += o * o;
                s[4] += m * o;
            }
        }
    }
    let inliers = if valid == 0 {
        0.0
    } else {
        inliers as f64 / valid as f64
    };
    let colour = (pairs >= MIN_COLOUR_PAIRS)
        .then(|| {
            let n = pairs as f64;
            let ncc: Vec<f64> = sums
                .iter()
                .filter_map(|s| {
                    let vm = s[2] / n - (s[0] / n).powi(2);
                    let vo = s[3] / n - (s[1] / n).powi(2);
                    // The model's spread in 0..255 units; the observed side may be rescaled,
                    // so only its being non-zero is asked.
                    (vm.sqrt() >= MIN_CHANNEL_STD && vo > 1e-12)
                        .then(|| (s[4] / n - s[0] / n * s[1] / n) / (vm * vo).sqrt())
                })
                .collect();
            (!ncc.is_empty()).then(|| ncc.iter().sum::<f64>() / ncc.len() as f64)
        })
        .flatten();
    let free = view
        .filter(|_| cfg.free_space_weight > 0.0)
        .and_then(|v| free_space(model, v, pose, cfg.free_space_m));
    FitScore {
        inliers,
        colour,
        free,
        total: inliers
            * (1.0 + cfg.colour_weight * colour.unwrap_or(0.0))
            * (-cfg.free_space_weight * free.unwrap_or(0.0)).exp(),
    }
}

/// The model's centroid and principal axes (object frame): the axes the hypotheses turn
/// about.
fn principal_axes(points: &[Vec3]) -> (Vector3<f64>, [Vector3<f64>; 3]) {
    let n = points.len().max(1) as f64;
    let c = points
        .iter()
        .fold(Vector3::zeros(), |a, p| a + Vector3::from(*p))
        / n;
    let cov = points.iter().fold(Matrix3::zeros(), |a, p| {
        let d = Vector3::from(*p) - c;
        a + d * d.transpose()
    });
    let eig = SymmetricEigen::new(cov);
    let axis = |k: usize| eig.eigenvectors.column(k).into_owned();
    (c, [axis(0), axis(1), axis(2)])
}

/// The seen part's centre (object frame) under `from`: the centroid of the model's points
/// that `from` puts within the ICP's first gate of an observed point (`seen`, a tree of the
/// observed points in the camera frame), the part of the object the depth shows, its hidden
/// side included. `None` when fewer than 3 points qualify or when it lies within half that
/// gate of the model's centroid `centre`.
///
/// A turn about the model's centroid keeps the object's centre where `from` put it, which
/// suits an object seen whole. When only a part of it is seen (a screwdriver's handle without
/// its shaft, a mask a segmenter cut short), that part is where the object is, and a half
/// turn about the model's centroid moves it by twice the distance between the two centres,
/// out of the ICP's reach; a turn about the seen part's centre keeps it in place.
fn seen_part_centre(
    model: &IcpModel,
    seen: &KdTree,
    from: &Pose,
    centre: &Vector3<f64>,
    icp: &IcpConfig,
) -> Option<Vector3<f64>> {
    let gate = icp.max_correspondence_m * icp.max_correspondence_m;
    let (sum, n) = model
        .points
        .iter()
        .filter(|q| seen.nearest_sq(&from.transform(q)) <= gate)
        .fold((Vector3::zeros(), 0usize), |(a, n), q| {
            (a + Vector3::from(*q), n + 1)
        });
    let local = sum / n.max(1) as f64;
    (n >= 3 && (local - centre).norm() > 0.5 * icp.max_correspondence_m).then_some(local)
}

/// The start pose turned by `angle` about `axis` (object frame) through `centre`: that point
/// of the object stays where the start put it.
#[cfg(test)]
fn turned(start: &Pose, centre: &Vector3<f64>, axis: &Vector3<f64>, angle: f64) -> Pose {
    turned_by(start, centre, &axis_angle((*axis).into(), angle))
}

/// `start` turned by `q` (in the model's frame) about the model point `centre`, which stays
/// where `start` puts it.
fn turned_by(start: &Pose, centre: &Vector3<f64>, q: &Matrix3<f64>) -> Pose {
    let r = start.r * q;
    Pose::new(r, start.t + start.r * centre - r * centre)
}

/// Tries `start` and its turns (module documentation), each fitted to `observed` by the ICP
/// under `icp`, and returns the best by [`score`] (with `observed_rgb` and `view` where
/// given), the start unless a turn beats it by
/// [`TurnConfig::margin`]; while a round turns, the next round starts from its choice
/// ([`TurnConfig::rounds`] at most). `start` itself is scored as given (fit it first if it
/// should be).
pub fn best_turn(
    model: &IcpModel,
    observed: &[Vec3],
    observed_rgb: Option<&[[f32; 3]]>,
    view: Option<&DepthView>,
    start: &Pose,
    icp: &IcpConfig,
    cfg: &TurnConfig,
) -> TurnOutcome {
    let start_score = score(model, observed, observed_rgb, view, start, cfg);
    let mut out = TurnOutcome {
        pose: *start,
        turned: false,
        hypotheses: 1,
        rounds: 0,
        start: start_score,
        chosen: start_score,
    };
    if model.points.is_empty() {
        return out;
    }
    let (centre, axes) = principal_axes(&model.points);
    // The screen's points: a subset spread evenly over the list.
    let step = observed.len().div_ceil(cfg.screen_points.max(1)).max(1);
    let few: Vec<Vec3> = observed.iter().step_by(step).copied().collect();
    let few_rgb: Option<Vec<[f32; 3]>> =
        observed_rgb.map(|c| c.iter().step_by(step).copied().collect());
    // The quick fit of the screen.
    let quick = IcpConfig {
        iterations: cfg.screen_iterations.max(1),
        min_pairs: icp.min_pairs.min(few.len().max(3)),
        ..*icp
    };
    // The observed points (camera frame) for the seen part's centre, indexed when a round
    // about it first runs.
    let mut seen: Option<KdTree> = None;
    // One round: every turn of `from` screened on the subset, the best few fitted and
    // scored on every point; the best of those.
    let round =
        |from: &Pose, c: &Vector3<f64>, turns: &[Matrix3<f64>]| -> Option<(Pose, FitScore)> {
            let mut screened: Vec<(f64, Pose)> = Vec::new();
            for q in turns {
                let h = turned_by(from, c, q);
                let fitted = refine(model, &few, &h, &quick).pose;
                let s = score(model, &few, few_rgb.as_deref(), view, &fitted, cfg);
                screened.push((s.total, h));
            }
            screened.sort_by(|a, b| b.0.total_cmp(&a.0));
            screened
                .iter()
                .take(cfg.finalists.max(1))
                .map(|(_, h)| {
                    let fitted = refine(model, observed, h, icp).pose;
                    (
                        fitted,
                        score(model, observed, observed_rgb, view, &fitted, cfg),
                    )
                })
                .reduce(|best, c| if c.1.total > best.1.total { c } else { best })
        };
    // A round's turns: about each principal axis, every step of a revolution.
    let axis_turns: Vec<Matrix3<f64>> = axes
        .iter()
        .flat_map(|axis| {
            (1..cfg.steps).map(move |k| {
                let angle = std::f64::consts::TAU * k as f64 / cfg.steps as f64;
                axis_angle((*axis).into(), angle)
            })
        })
        .collect();
    let per_round = axis_turns.len();
    // The rounds turn about the model's centroid; when one does not turn, one more round
    // turns about the seen part's centre ([`seen_part_centre`]), and when that turns, the
    // rounds about the centroid go on from its choice. When they end on a pose that explains
    // too little, the global search, and the rounds again from its choice when it wins.
    let mut about_seen = false;
    let mut rounds_until = cfg.rounds.max(1);
    let mut searched = false;
    loop {
        while out.rounds < rounds_until {
            let c = if about_seen {
                let seen = seen.get_or_insert_with(|| {
                    let finite: Vec<Vec3> = observed
                        .iter()
                        .filter(|p| p.iter().all(|c| c.is_finite()))
                        .copied()
                        .collect();
                    KdTree::new(&finite)
                });
                seen_part_centre(model, seen, &out.pose, &centre, icp)
            } else {
                Some(centre)
            };
            let Some(c) = c else { break };
            out.rounds += 1;
            out.hypotheses += per_round;
            if out.take(round(&out.pose, &c, &axis_turns), cfg.margin) {
                about_seen = false;
            } else if !about_seen {
                about_seen = true;
            } else {
                break;
            }
        }
        if searched || out.chosen.inliers >= cfg.global_below {
            break;
        }
        searched = true;
        let everywhere = rotation_grid(cfg.global_directions, cfg.steps);
        out.rounds += 1;
        out.hypotheses += everywhere.len();
        if !out.take(round(&out.pose, &centre, &everywhere), cfg.margin) {
            break;
        }
        about_seen = false;
        rounds_until = out.rounds + cfg.rounds.max(1);
    }
    out
}

impl TurnOutcome {
    /// Takes a round's best `found` when it beats the chosen pose by `margin`; says whether it
    /// did.
    fn take(&mut self, found: Option<(Pose, FitScore)>, margin: f64) -> bool {
        match found {
            Some((pose, s)) if s.total > self.chosen.total + margin => {
                self.pose = pose;
                self.chosen = s;
                self.turned = true;
                true
            }
            _ => false,
        }
    }
}

/// Rotations spread over the whole group: each of `directions` unit vectors (a Fibonacci
/// sphere) as the image of the z axis, with `spins` turns about it (every `360° / spins`).
fn rotation_grid(directions: usize, spins: usize) -> Vec<Matrix3<f64>> {
    let n = directions.max(1);
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut out = Vec::with_capacity(n * spins.max(1));
    for i in 0..n {
        let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = golden * i as f64;
        let d = Vector3::new(r * phi.cos(), r * phi.sin(), z);
        // The rotation taking z to d: about z × d by the angle between them.
        let tilt = {
            let axis = Vector3::z().cross(&d);
            let angle = z.clamp(-1.0, 1.0).acos();
            if axis.norm() < 1e-9 {
                if z > 0.0 {
                    Matrix3::identity()
                } else {
                    axis_angle([1.0, 0.0, 0.0], std::f64::consts::PI)
                }
            } else {
                axis_angle(axis.normalize().into(), angle)
            }
        };
        for k in 0..spins.max(1) {
            let spin = axis_angle(
                [0.0, 0.0, 1.0],
                std::f64::consts::TAU * k as f64 / spins.max(1) as f64,
            );
            out.push(tilt * spin);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::re;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Samples of a `sx x sy x sz` box centred on the origin with their colour: a red box whose
    /// +x half of the top face (+z) carries a yellow band, so a half turn about z looks the same
    /// in the depth but not in the colours.
    fn printed_box(n: usize, size: [f64; 3], seed: u64) -> (Vec<Vec3>, Vec<[u8; 3]>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let areas = [size[1] * size[2], size[0] * size[2], size[0] * size[1]];
        let total: f64 = areas.iter().sum::<f64>() * 2.0;
        let mut pts = Vec::with_capacity(n);
        let mut cols = Vec::with_capacity(n);
        for _ in 0..n {
            let mut pick = rng.random::<f64>() * total;
            let mut axis = 0;
            while pick > 2.0 * areas[axis] && axis < 2 {
                pick -= 2.0 * areas[axis];
                axis += 1;
            }
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let mut p = [0.0; 3];
            for k in 0..3 {
                p[k] = if k == axis {
                    sign * size[k] / 2.0
                } else {
                    (rng.random::<f64>() - 0.5) * size[k]
                };
            }
            let band = axis == 2 && sign > 0.0 && p[0] > 0.02 && p[0] < 0.06;
            cols.push(if band { [240, 210, 60] } else { [200, 40, 30] });
            pts.push(p);
        }
        (pts, cols)
    }

    /// What the camera sees of the box at `gt`: the points whose face looks at the camera
    /// (top and front), with their colours scaled and shifted as a camera's exposure would.
    fn observe(pts: &[Vec3], cols: &[[u8; 3]], gt: &Pose) -> (Vec<Vec3>, Vec<[f32; 3]>) {
        let mut obs = Vec::new();
        let mut rgb = Vec::new();
        for (p, c) in pts.iter().zip(cols) {
            let cam = gt.r * Vector3::from(*p) + gt.t;
            // Visible if the point is on the camera's side of the box centre along the
            // direction to the camera: a crude but sufficient test for a convex box.
            let to_cam = -(gt.t).normalize();
            let local = gt.r * Vector3::from(*p);
            if local.dot(&to_cam) > 0.0 {
                obs.push([cam.x, cam.y, cam.z]);
                rgb.push(c.map(|v| 0.7 * f32::from(v) + 12.0));
            }
        }
        (obs, rgb)
    }

    fn scene() -> (IcpModel, Vec<Vec3>, Vec<[f32; 3]>, Pose) {
        let (pts, cols) = printed_box(3000, [0.16, 0.10, 0.05], 3);
        let gt = Pose::new(
            axis_angle([1.0, 0.0, 0.0], 2.3) * axis_angle([0.0, 0.0, 1.0], 0.4),
            Vector3::new(0.05, -0.02, 0.7),
        );
        let (obs, rgb) = observe(&pts, &cols, &gt);
        let model = IcpModel::new(&pts).with_colours(&cols).unwrap();
        (model, obs, rgb, gt)
    }

    #[test]
    fn the_colours_undo_a_half_turn_the_depth_cannot_see() {
        let (model, obs, rgb, gt) = scene();
        let (centre, _) = principal_axes(model.points());
        // The network's answer: right place, read back to front (half a turn about the box's
        // thin axis, z), a little off besides.
        let start = turned(
            &Pose::new(gt.r * axis_angle([0.3, 0.2, 1.0], 0.05), gt.t),
            &centre,
            &Vector3::z(),
            std::f64::consts::PI,
        );
        assert!(re(&start.r, &gt.r) > 3.0);
        let cfg = TurnConfig::default();
        let out = best_turn(
            &model,
            &obs,
            Some(&rgb),
            None,
            &start,
            &IcpConfig::default(),
            &cfg,
        );
        assert!(out.turned, "{out:?}");
        assert!(
            re(&out.pose.r, &gt.r) < 5f64.to_radians(),
            "turned to {:.1} deg off",
            re(&out.pose.r, &gt.r).to_degrees()
        );
        assert!((out.pose.t - gt.t).norm() < 0.01);
        assert!(out.chosen.colour.unwrap() > 0.9, "{out:?}");
        assert!(out.start.colour.unwrap() < 0.5, "{out:?}");
        // Without the colours the two are even and the start is kept.
        let plain = IcpModel::new(model.points());
        let out = best_turn(
            &plain,
            &obs,
            None,
            None,
            &start,
            &IcpConfig::default(),
            &cfg,
        );
        assert!(!out.turned, "{out:?}");
        assert_eq!(out.pose, start);
    }

    #[test]
    fn the_depth_undoes_a_quarter_turn_and_a_right_start_is_kept() {
        let (model, obs, rgb, gt) = scene();
        let (centre, _) = principal_axes(model.points());
        let start = turned(&gt, &centre, &Vector3::z(), std::f64::consts::FRAC_PI_2);
        let plain = IcpModel::new(model.points());
        let cfg = TurnConfig::default();
        let out = best_turn(
            &plain,
            &obs,
            None,
            None,
            &start,
            &IcpConfig::default(),
            &cfg,
        );
        assert!(out.turned, "{out:?}");
        // Without colours a half turn of the box fits the depth as well as the truth.
        let off = re(&out.pose.r, &gt.r).to_degrees();
        assert!(off < 3.0 || (off - 180.0).abs() < 3.0, "{off:.1} deg off");
        assert!(
            out.chosen.inliers > 0.95 && out.start.inliers < 0.8,
            "{out:?}"
        );
        // With them it lands on the truth.
        let out = best_turn(
            &model,
            &obs,
            Some(&rgb),
            None,
            &start,
            &IcpConfig::default(),
            &cfg,
        );
        assert!(re(&out.pose.r, &gt.r).to_degrees() < 3.0, "{out:?}");
        // From the truth nothing beats the start.
        let out = best_turn(
            &model,
            &obs,
            Some(&rgb),
            None,
            &gt,
            &IcpConfig::default(),
            &cfg,
        );
        assert!(!out.turned, "{out:?}");
        // Two rounds that do not turn: 33 turns about the model's centroid, and as many
        // about the seen faces' centre, which lies more than 1 cm from it.
        assert_eq!((out.rounds, out.hypotheses), (2, 1 + 2 * 33));
    }

    #[test]
    fn further_rounds_undo_two_turns_that_one_round_cannot() {
        let (model, obs, rgb, gt) = scene();
        let (centre, _) = principal_axes(model.points());
        let off = |p: &Pose| re(&p.r, &gt.r).to_degrees();
        let icp = IcpConfig::default();
        // The rounds alone, without the global search (its own test below).
        let rounds = TurnConfig {
            global_below: 0.0,
            ..TurnConfig::default()
        };
        let one = TurnConfig {
            rounds: 1,
            ..rounds
        };
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let quarter = std::f64::consts::FRAC_PI_2;
        // The truth turned about one principal axis and then about another, by a quarter or
        // half turn each (a half and a half is one half turn about the third axis, left out).
        let (mut cases, mut one_round_right) = (0, 0);
        for a in 0..3 {
            for b in (0..3).filter(|&b| b != a) {
                for (ta, tb) in [(1.0, 1.0), (2.0, 1.0), (1.0, 2.0)] {
                    let start = turned(
                        &turned(&gt, &centre, &axes[a], ta * quarter),
                        &centre,
                        &axes[b],
                        tb * quarter,
                    );
                    assert!(off(&start) > 90.0);
                    let out = best_turn(&model, &obs, Some(&rgb), None, &start, &icp, &one);
                    assert_eq!(out.rounds, 1);
                    one_round_right += usize::from(off(&out.pose) < 3.0);
                    let out = best_turn(&model, &obs, Some(&rgb), None, &start, &icp, &rounds);
                    assert!(
                        off(&out.pose) < 3.0,
                        "axes {a}, {b} by {ta}, {tb} quarters: {:.1} deg off after {} rounds",
                        off(&out.pose),
                        out.rounds
                    );
                    assert_eq!(out.hypotheses, 1 + 33 * out.rounds);
                    // The search stops at the first round that does not turn.
                    assert!(out.rounds < TurnConfig::default().rounds, "{out:?}");
                    cases += 1;
                }
            }
        }
        assert_eq!(cases, 18);
        assert!(one_round_right <= cases / 2, "{one_round_right} of {cases}");
    }

    #[test]
    fn the_rotation_grid_covers_the_whole_group() {
        let grid = rotation_grid(32, 12);
        assert_eq!(grid.len(), 32 * 12);
        for q in &grid {
            assert!((q.transpose() * q - Matrix3::identity()).norm() < 1e-9);
            assert!((q.determinant() - 1.0).abs() < 1e-9);
        }
        // Every one of many random rotations lies within 30° (the ICP's reach,
        // `IcpConfig::max_rotation_rad`) of one of the grid's.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst: f64 = 0.0;
        for _ in 0..5000 {
            let axis = [
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            ];
            let r = axis_angle(axis, rng.random::<f64>() * std::f64::consts::PI);
            let nearest = grid
                .iter()
                .map(|q| re(q, &r).to_degrees())
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(nearest);
        }
        assert!(
            worst < 30.0,
            "{worst:.1} deg from the nearest grid rotation"
        );
    }

    #[test]
    fn a_pose_that_explains_too_little_is_searched_for_over_every_rotation() {
        let (model, obs, rgb, gt) = scene();
        let (centre, _) = principal_axes(model.points());
        let off = |p: &Pose| re(&p.r, &gt.r).to_degrees();
        let icp = IcpConfig::default();
        // One round of turns about the principal axes, with and without the search after it.
        let searched = TurnConfig {
            rounds: 1,
            ..TurnConfig::default()
        };
        let one_round = TurnConfig {
            global_below: 0.0,
            ..searched
        };
        let (mut cases, mut one_round_wrong) = (0, 0);
        // The truth turned about oblique axes, between the principal ones, by 100-160°.
        for (axis, angle) in [
            ([1.0, 1.0, 0.3], 2.1),
            ([0.4, -1.0, 1.0], 2.6),
            ([1.0, 0.2, -0.8], 1.8),
            ([-0.3, 0.9, 0.9], 2.4),
        ] {
            let start = turned_by(&gt, &centre, &axis_angle(axis, angle));
            assert!(off(&start) > 90.0);
            let out = best_turn(&model, &obs, Some(&rgb), None, &start, &icp, &one_round);
            if off(&out.pose) > 3.0 {
                one_round_wrong += 1;
                // What the round leaves explains too little: the search's cue.
                assert!(out.chosen.inliers < searched.global_below, "{out:?}");
            }
            let out = best_turn(&model, &obs, Some(&rgb), None, &start, &icp, &searched);
            assert!(
                off(&out.pose) < 3.0,
                "axis {axis:?} by {angle}: {:.1} deg off ({out:?})",
                off(&out.pose)
            );
            cases += 1;
        }
        // One round about the principal axes misses some of these; the search finds them all.
        assert!(one_round_wrong >= 2, "{one_round_wrong} of {cases}");
        // From the truth it never runs: the pose explains every point.
        let out = best_turn(
            &model,
            &obs,
            Some(&rgb),
            None,
            &gt,
            &icp,
            &TurnConfig::default(),
        );
        assert!(!out.turned && out.chosen.inliers > 0.9, "{out:?}");
        assert_eq!(out.hypotheses, 1 + 33 * out.rounds);
    }

    #[test]
    fn colours_that_match_on_a_few_points_do_not_outweigh_a_whole_fit() {
        let (model, obs, rgb, gt) = scene();
        let cfg = TurnConfig::default();
        let truth = score(&model, &obs, Some(&rgb), None, &gt, &cfg);
        // A model of the +x half of the top face alone, yellow band included: where it
        // matches, its colours correlate perfectly, but it explains a small share of what the
        // camera sees (as a wrong pose that lines up one printed patch does).
        let (pts, cols) = printed_box(3000, [0.16, 0.10, 0.05], 3);
        let (part, part_cols): (Vec<Vec3>, Vec<[u8; 3]>) = pts
            .iter()
            .zip(&cols)
            .filter(|(p, _)| p[2] > 0.0249 && p[0] > 0.0)
            .map(|(p, c)| (*p, *c))
            .unzip();
        let partial = IcpModel::new(&part).with_colours(&part_cols).unwrap();
        let s = score(&partial, &obs, Some(&rgb), None, &gt, &cfg);
        assert!(s.inliers < 0.35 && s.colour.unwrap() > 0.8, "{s:?}");
        // Colour counts in proportion to the points it is measured on.
        assert!(
            s.total <= s.inliers * (1.0 + cfg.colour_weight) + 1e-12,
            "{s:?}"
        );
        assert!(truth.total > 2.0 * s.total, "{truth:?} against {s:?}");
    }

    #[test]
    fn scores_and_config_checks() {
        let (model, obs, rgb, gt) = scene();
        let cfg = TurnConfig::default();
        let s = score(&model, &obs, Some(&rgb), None, &gt, &cfg);
        assert!(s.inliers > 0.99 && s.colour.unwrap() > 0.99, "{s:?}");
        assert!(
            (s.total - s.inliers * (1.0 + cfg.colour_weight * s.colour.unwrap())).abs() < 1e-12
        );
        // Far away: nothing matches, no colours to compare.
        let away = Pose::new(gt.r, gt.t + Vector3::new(0.5, 0.0, 0.0));
        let s = score(&model, &obs, Some(&rgb), None, &away, &cfg);
        assert_eq!((s.inliers, s.colour), (0.0, None));
        assert!(model.clone().with_colours(&[[0, 0, 0]]).is_err());
        assert!(cfg.validate().is_ok());
        for bad in [
            TurnConfig { steps: 1, ..cfg },
            TurnConfig {
                inlier_m: 0.0,
                ..cfg
            },
            TurnConfig {
                margin: f64::NAN,
                ..cfg
            },
            TurnConfig {
                colour_weight: -1.0,
                ..cfg
            },
            TurnConfig { rounds: 0, ..cfg },
            TurnConfig {
                free_space_m: 0.0,
                ..cfg
            },
            TurnConfig {
                free_space_weight: f64::INFINITY,
                ..cfg
            },
            TurnConfig {
                global_below: 1.5,
                ..cfg
            },
            TurnConfig {
                global_directions: 0,
                ..cfg
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
        let k = crate::Intrinsics::new(100.0, 100.0, 10.0, 10.0).unwrap();
        assert!(DepthView::new(k, (0, 0), (4, 3), vec![1.0; 11]).is_err());
        let v = DepthView::new(k, (5, 7), (2, 2), vec![1.0, 0.0, f32::NAN, 2.0]).unwrap();
        assert_eq!(v.depth_at(5.2, 6.8), Some(1.0));
        assert_eq!(v.depth_at(6.4, 8.4), Some(2.0));
        assert_eq!((v.depth_at(6.0, 7.0), v.depth_at(5.0, 8.0)), (None, None));
        assert_eq!((v.depth_at(4.0, 7.0), v.depth_at(7.0, 7.0)), (None, None));
    }

    /// Points on the surface of the box between corners `lo` and `hi`, about `per_m2` of
    /// them per square metre.
    fn box_surface(lo: Vec3, hi: Vec3, per_m2: f64, rng: &mut ChaCha8Rng) -> Vec<Vec3> {
        let size = [0, 1, 2].map(|k| hi[k] - lo[k]);
        let mut pts = Vec::new();
        for axis in 0..3 {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            let n = (per_m2 * size[a] * size[b]).round() as usize;
            for side in [lo[axis], hi[axis]] {
                for _ in 0..n {
                    let mut p = [0.0; 3];
                    p[axis] = side;
                    p[a] = lo[a] + rng.random::<f64>() * size[a];
                    p[b] = lo[b] + rng.random::<f64>() * size[b];
                    pts.push(p);
                }
            }
        }
        pts
    }

    /// A mug-like model: a box 10 x 8 x 6 cm with a handle 6 cm long and 1 cm thick on its
    /// +x face.
    fn mug(per_m2: f64, seed: u64) -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut pts = box_surface([-0.05, -0.04, -0.03], [0.05, 0.04, 0.03], per_m2, &mut rng);
        pts.extend(box_surface(
            [0.05, -0.005, -0.005],
            [0.11, 0.005, 0.005],
            per_m2,
            &mut rng,
        ));
        pts
    }

    /// The depth image of `pts` at `pose` (each point splatted on its nearest pixel, the
    /// nearest point winning) in front of a wall at 1 m, and the points the camera sees.
    fn render(
        pts: &[Vec3],
        pose: &Pose,
        k: &crate::Intrinsics,
        w: u32,
        h: u32,
    ) -> (DepthView, Vec<Vec3>) {
        let wall = 1.0f32;
        let mut depth = vec![wall; (w * h) as usize];
        for q in pts {
            let p = pose.transform(q);
            let [u, v] = k.project(&p).unwrap();
            let (c, r) = (u.round(), v.round());
            if c >= 0.0 && r >= 0.0 && c < f64::from(w) && r < f64::from(h) {
                let d = &mut depth[r as usize * w as usize + c as usize];
                *d = d.min(p[2] as f32);
            }
        }
        let seen = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .filter_map(|(r, c)| {
                let d = depth[(r * w + c) as usize];
                (d < wall).then(|| k.backproject(f64::from(c), f64::from(r), f64::from(d)))
            })
            .collect();
        (DepthView::new(*k, (0, 0), (w, h), depth).unwrap(), seen)
    }

    #[test]
    fn free_space_undoes_a_turn_that_puts_the_handle_where_the_camera_sees_through() {
        // The mug seen straight on its -x face with the handle behind it: the masked depth
        // is one flat face, which the mug turned half way (handle towards the camera) fits as
        // well. The depth image says the handle cannot be there: the camera sees the face
        // through it.
        let k = crate::Intrinsics::new(300.0, 300.0, 100.0, 80.0).unwrap();
        let gt = Pose::new(
            axis_angle([0.0, 0.0, 1.0], 0.4)
                * axis_angle([0.0, 1.0, 0.0], -std::f64::consts::FRAC_PI_2),
            Vector3::new(0.01, -0.005, 0.6),
        );
        let (view, obs) = render(&mug(4.0e6, 1), &gt, &k, 200, 160);
        assert!(obs.len() > 800, "{} points seen", obs.len());
        let model = IcpModel::new(&mug(6.0e4, 2));
        // The body where the truth has it, the handle towards the camera.
        let start = Pose::new(
            gt.r * axis_angle([0.0, 0.0, 1.0], std::f64::consts::PI),
            gt.t,
        );
        assert!(re(&start.r, &gt.r).to_degrees() > 179.0);
        let cfg = TurnConfig::default();
        let (truth, wrong) = (
            score(&model, &obs, None, Some(&view), &gt, &cfg),
            score(&model, &obs, None, Some(&view), &start, &cfg),
        );
        // Both explain the face; only the wrong one puts surface in free space.
        assert!(
            truth.inliers > 0.95 && wrong.inliers > 0.95,
            "{truth:?} {wrong:?}"
        );
        assert!(truth.free.unwrap() < 0.02, "{truth:?}");
        assert!(wrong.free.unwrap() > 0.03, "{wrong:?}");
        assert!(
            truth.total > wrong.total + cfg.margin,
            "{truth:?} {wrong:?}"
        );
        // Without the depth image the two are even and the wrong start is kept.
        let icp = IcpConfig::default();
        let out = best_turn(&model, &obs, None, None, &start, &icp, &cfg);
        assert!(re(&out.pose.r, &gt.r).to_degrees() > 90.0, "{out:?}");
        // With it the turns find the truth, and from the truth nothing beats it.
        let out = best_turn(&model, &obs, None, Some(&view), &start, &icp, &cfg);
        assert!(out.turned, "{out:?}");
        assert!(re(&out.pose.r, &gt.r).to_degrees() < 5.0, "{out:?}");
        assert!((out.pose.t - gt.t).norm() < 0.01, "{out:?}");
        let out = best_turn(&model, &obs, None, Some(&view), &gt, &icp, &cfg);
        assert!(!out.turned, "{out:?}");
        // A weight of 0 ignores the view.
        let off = TurnConfig {
            free_space_weight: 0.0,
            ..cfg
        };
        let s = score(&model, &obs, None, Some(&view), &start, &off);
        assert_eq!((s.free, s.total), (None, s.inliers));
    }

    /// A screwdriver-like model lying along x on a table: a red handle 9 x 3.2 x 2.4 cm with
    /// a yellow stripe along the middle of its top and bottom (the same under a half turn
    /// about z, or about x, through the handle's centre), and a grey shaft 11 cm long and
    /// 1 cm thick on its axis. Points with their colours, about `per_m2` per square metre.
    fn tool(per_m2: f64, seed: u64) -> (Vec<Vec3>, Vec<[u8; 3]>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let handle = box_surface(
            [0.0, -0.016, -0.012],
            [0.09, 0.016, 0.012],
            per_m2,
            &mut rng,
        );
        let shaft = box_surface(
            [0.09, -0.005, -0.005],
            [0.2, 0.005, 0.005],
            per_m2,
            &mut rng,
        );
        let mut cols: Vec<[u8; 3]> = handle
            .iter()
            .map(|p| {
                if p[1].abs() < 0.004 && p[2].abs() > 0.0119 {
                    [240, 200, 30]
                } else {
                    [190, 25, 25]
                }
            })
            .collect();
        cols.extend(shaft.iter().map(|_| [185, 190, 195]));
        let mut pts = handle;
        pts.extend(shaft);
        (pts, cols)
    }

    /// What a camera above a green table at 0.6 m sees of the tool: the depth view, the
    /// masked points and colours of a mask that holds the handle only (as a segmenter that
    /// misses a thin grey shaft gives), the model (with colours), the GT pose and the pose
    /// turned half way about the table's normal through the handle's centre. The table ends
    /// at the handle's far end (beyond it the camera sees a floor at 1 m), where the turned
    /// pose puts the shaft.
    fn tool_scene() -> (DepthView, Vec<Vec3>, Vec<[f32; 3]>, IcpModel, Pose, Pose) {
        let k = crate::Intrinsics::new(300.0, 300.0, 100.0, 80.0).unwrap();
        let (w, h) = (200u32, 160u32);
        let table = 0.6f32;
        let gt = Pose::new(
            axis_angle([0.0, 0.0, 1.0], 0.3) * axis_angle([1.0, 0.0, 0.0], std::f64::consts::PI),
            Vector3::new(-0.08, 0.01, f64::from(table) - 0.012),
        );
        let (dense, dense_cols) = tool(3.0e6, 1);
        let mut depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let p = k.backproject(f64::from(i % w), f64::from(i / w), f64::from(table));
                let local = gt.r.transpose() * (Vector3::from(p) - gt.t);
                if local.x < -0.005 { 1.0 } else { table }
            })
            .collect();
        let mut rgb = vec![[60u8, 150, 60]; (w * h) as usize];
        let mut on_handle = vec![false; (w * h) as usize];
        for (q, c) in dense.iter().zip(&dense_cols) {
            let p = gt.transform(q);
            let [u, v] = k.project(&p).unwrap();
            let (col, row) = (u.round(), v.round());
            if col < 0.0 || row < 0.0 || col >= f64::from(w) || row >= f64::from(h) {
                continue;
            }
            let i = row as usize * w as usize + col as usize;
            if (p[2] as f32) < depth[i] {
                depth[i] = p[2] as f32;
                rgb[i] = *c;
                on_handle[i] = q[0] < 0.09;
            }
        }
        let (mut obs, mut obs_rgb) = (Vec::new(), Vec::new());
        for i in (0..depth.len()).filter(|&i| on_handle[i]) {
            let (c, r) = ((i % w as usize) as f64, (i / w as usize) as f64);
            obs.push(k.backproject(c, r, f64::from(depth[i])));
            obs_rgb.push(rgb[i].map(f32::from));
        }
        assert!(obs.len() > 300, "{} handle points seen", obs.len());
        let view = DepthView::new(k, (0, 0), (w, h), depth).unwrap();
        let (pts, cols) = tool(1.5e5, 2);
        let model = IcpModel::new(&pts).with_colours(&cols).unwrap();
        let flipped = turned(
            &gt,
            &Vector3::new(0.045, 0.0, 0.0),
            &Vector3::z(),
            std::f64::consts::PI,
        );
        assert!(re(&flipped.r, &gt.r).to_degrees() > 179.0);
        (view, obs, obs_rgb, model, gt, flipped)
    }

    #[test]
    fn a_part_seen_alone_is_turned_about_its_own_centre() {
        // The table ends at the handle's far end: the half-turned pose puts the shaft where
        // the camera sees the floor through it. The half turn about the model's centroid
        // (2.4 cm along the shaft from the handle's centre) moves the handle 5 cm off the
        // points it explains, out of the ICP's reach; the round about the seen part's
        // centre keeps it in place.
        let (view, obs, obs_rgb, model, gt, flipped) = tool_scene();
        let (cfg, icp) = (TurnConfig::default(), IcpConfig::default());
        let (c, _) = principal_axes(model.points());
        let handle = Vector3::new(0.045, 0.0, 0.0);
        assert!((c - handle).norm() > 0.02, "{c:?}");
        let about_centroid = turned(&flipped, &c, &Vector3::z(), std::f64::consts::PI);
        let fitted = refine(&model, &obs, &about_centroid, &icp).pose;
        assert!((fitted.t - gt.t).norm() > 0.03, "{fitted:?}");
        // The shaft's direction and the handle's place (the tool is the same upside down).
        let off = |p: &Pose| {
            let (a, b) = (p.r * Vector3::x(), gt.r * Vector3::x());
            let at = |q: &Pose| q.r * handle + q.t;
            (a.angle(&b).to_degrees(), (at(p) - at(&gt)).norm())
        };
        assert!(off(&flipped).0 > 179.0);
        let out = best_turn(
            &model,
            &obs,
            Some(&obs_rgb),
            Some(&view),
            &flipped,
            &icp,
            &cfg,
        );
        let (deg, m) = off(&out.pose);
        assert!(
            out.turned && deg < 5.0 && m < 0.01,
            "{deg} deg, {m} m: {out:?}"
        );
        // Without the depth around the mask nothing tells the two apart: the masked depth
        // and colours fit both, and the wrong start is kept.
        let out = best_turn(&model, &obs, Some(&obs_rgb), None, &flipped, &icp, &cfg);
        assert!(!out.turned && off(&out.pose).0 > 170.0, "{out:?}");
        // From the truth nothing beats it: the rounds about the centroid and the seen part
        // do not turn.
        let out = best_turn(&model, &obs, Some(&obs_rgb), Some(&view), &gt, &icp, &cfg);
        assert!(!out.turned, "{out:?}");
        assert_eq!((out.rounds, out.hypotheses), (2, 1 + 2 * 33));
    }
}
