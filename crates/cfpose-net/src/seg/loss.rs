//! The segmentation losses: per-pixel cross-entropy (optionally class-weighted) plus an
//! optional soft Dice term (Milletari et al. 2016) over the object classes, which scores each
//! object's overlap directly (what mIoU measures) whatever its size.

use tch::{Kind, Reduction, Tensor};

use super::data::IGNORE_CLASS;

/// Added to the Dice numerator and denominator (a class absent from a batch and not
/// predicted scores 1, not 0/0).
pub const DICE_SMOOTH: f64 = 1.0;

/// Cross-entropy of logits [B, C, H, W] against class targets [B, H, W] (pixels at
/// [`IGNORE_CLASS`] skipped), weighted per class by `weights` [C] when given, plus
/// `dice_weight` × [`soft_dice_loss`]. Returns a scalar.
pub fn segmentation_loss(
    logits: &Tensor,
    target: &Tensor,
    weights: Option<&Tensor>,
    dice_weight: f64,
) -> Tensor {
    let ce = logits.cross_entropy_loss(target, weights, Reduction::Mean, IGNORE_CLASS, 0.0);
    if dice_weight > 0.0 {
        ce + soft_dice_loss(logits, target) * dice_weight
    } else {
        ce
    }
}

/// 1 − the mean over the object classes (1 … C−1; background excluded) of the soft Dice
/// coefficient (2 Σ p·y + s) / (Σ p + Σ y + s) over the batch's pixels, p the softmax
/// probability and y the one-hot target; ignored pixels count for no class. A scalar in
/// [0, 1].
pub fn soft_dice_loss(logits: &Tensor, target: &Tensor) -> Tensor {
    let classes = logits.size()[1];
    let valid = target.ne(IGNORE_CLASS); // [B, H, W]
    let safe = target.where_scalarother(&valid, 0); // [B, H, W], ignored → 0
    let onehot = safe
        .one_hot(classes)
        .permute([0, 3, 1, 2])
        .to_kind(Kind::Float)
        * valid.unsqueeze(1).to_kind(Kind::Float); // [B, C, H, W]
    let probs = logits.softmax(1, Kind::Float) * valid.unsqueeze(1).to_kind(Kind::Float); // [B, C, H, W]
    let dims: &[i64] = &[0, 2, 3];
    let inter = (&probs * &onehot).sum_dim_intlist(dims, false, Kind::Float); // [C]
    let total = probs.sum_dim_intlist(dims, false, Kind::Float)
        + onehot.sum_dim_intlist(dims, false, Kind::Float); // [C]
    let dice = (inter * 2.0 + DICE_SMOOTH) / (total + DICE_SMOOTH); // [C]
    1.0 - dice.narrow(0, 1, classes - 1).mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn dice_is_zero_for_a_confident_match_and_large_for_a_miss() {
        // 1 × 4 pixels, classes 0..3; target background, 1, 2, ignored.
        let target = Tensor::from_slice(&[0i64, 1, 2, IGNORE_CLASS]).view([1, 1, 4]);
        let confident = |classes: [i64; 4]| {
            let mut l = vec![0f32; 3 * 4];
            for (p, &c) in classes.iter().enumerate() {
                l[c as usize * 4 + p] = 50.0;
            }
            Tensor::from_slice(&l).view([1, 3, 1, 4])
        };
        let right = soft_dice_loss(&confident([0, 1, 2, 1]), &target).double_value(&[]);
        assert!(right.abs() < 1e-6, "{right}");
        // Objects 1 and 2 swapped: each class has Σp = Σy = 1 and no overlap, so Dice
        // (0 + 1) / (2 + 1) = 1/3 and the loss 2/3.
        let swapped = soft_dice_loss(&confident([0, 2, 1, 0]), &target).double_value(&[]);
        assert!((swapped - 2.0 / 3.0).abs() < 1e-6, "{swapped}");
        // The total adds the term to cross-entropy; weight 0 is cross-entropy alone.
        let logits = Tensor::randn([1, 3, 1, 4], (Kind::Float, Device::Cpu));
        let ce = segmentation_loss(&logits, &target, None, 0.0).double_value(&[]);
        let both = segmentation_loss(&logits, &target, None, 0.5).double_value(&[]);
        let dice = soft_dice_loss(&logits, &target).double_value(&[]);
        assert!((both - ce - 0.5 * dice).abs() < 1e-5);
    }
}
