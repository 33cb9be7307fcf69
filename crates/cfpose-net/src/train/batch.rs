//! Samples of the data crate stacked into the network's input tensors.

use cfpose_data::sample::Sample;
use tch::{Device, Kind, Tensor};

use crate::{NetError, Result};

/// One batch on a device: what the estimator, the losses and the refiner read.
#[derive(Debug)]
pub struct BatchTensors {
    /// Normalised crops [B, 3, H, W].
    pub img: Tensor,
    /// Camera-frame clouds, metres, [B, N, 3].
    pub points: Tensor,
    /// Pixel indices into the crops, int64 [B, 1, N].
    pub choose: Tensor,
    /// 0-based class indices, int64 [B].
    pub obj: Tensor,
    /// Model points, object frame, [B, M, 3] (M = 0 without ground truth).
    pub model_points: Tensor,
    /// Model points under the GT pose (plus the augmentation offset), [B, M, 3].
    pub target: Tensor,
    /// Whether each element's object uses ADD-S.
    pub symmetric: Vec<bool>,
}

impl BatchTensors {
    /// Batch size.
    pub fn len(&self) -> usize {
        self.symmetric.len()
    }

    pub fn is_empty(&self) -> bool {
        self.symmetric.is_empty()
    }
}

/// Stacks `samples` (all with one crop size, N and M) on `device`.
pub fn stack(samples: &[Sample], device: Device) -> Result<BatchTensors> {
    let first = samples.first().ok_or_else(|| NetError::Input {
        what: "batch".into(),
        reason: "no samples".into(),
    })?;
    let (h, w) = first.crop_hw;
    let n = first.choose.len();
    let m = first.model_points_m.len();
    for s in samples {
        if s.crop_hw != (h, w) || s.choose.len() != n || s.cloud_m.len() != n {
            return Err(NetError::Input {
                what: "batch".into(),
                reason: format!(
                    "samples differ: crop {:?} with {} points vs crop {:?} with {n} (a batch \
                     needs one crop size and N; build it with SampleSet::get_batch)",
                    s.crop_hw,
                    s.choose.len(),
                    (h, w)
                ),
            });
        }
        if s.model_points_m.len() != m || s.target_m.len() != m {
            return Err(NetError::Input {
                what: "batch".into(),
                reason: format!(
                    "samples differ in model points: {} vs {m}",
                    s.model_points_m.len()
                ),
            });
        }
    }
    let b = samples.len() as i64;
    let (h, w, n, m) = (i64::from(h), i64::from(w), n as i64, m as i64);
    let floats = |v: Vec<f32>, shape: &[i64]| Tensor::from_slice(&v).view(shape).to_device(device);
    let img = floats(
        samples
            .iter()
            .flat_map(|s| s.image.iter().copied())
            .collect(),
        &[b, 3, h, w],
    );
    let points = floats(
        samples
            .iter()
            .flat_map(|s| s.cloud_m.iter().flatten().copied())
            .collect(),
        &[b, n, 3],
    );
    let model_points = floats(
        samples
            .iter()
            .flat_map(|s| s.model_points_m.iter().flatten().copied())
            .collect(),
        &[b, m, 3],
    );
    let target = floats(
        samples
            .iter()
            .flat_map(|s| s.target_m.iter().flatten().copied())
            .collect(),
        &[b, m, 3],
    );
    let choose: Vec<i64> = samples
        .iter()
        .flat_map(|s| s.choose.iter().copied())
        .collect();
    let obj: Vec<i64> = samples.iter().map(|s| s.class_index as i64).collect();
    Ok(BatchTensors {
        img,
        points,
        choose: Tensor::from_slice(&choose)
            .view([b, 1, n])
            .to_device(device),
        obj: Tensor::from_slice(&obj)
            .to_kind(Kind::Int64)
            .to_device(device),
        model_points,
        target,
        symmetric: samples.iter().map(|s| s.symmetric).collect(),
    })
}

/// Indices of `samples` grouped by crop size (reference crops of frames of different sizes
/// cannot share a batch), in first-seen order.
pub fn group_by_crop(samples: &[Sample]) -> Vec<Vec<usize>> {
    let mut groups: Vec<((u32, u32), Vec<usize>)> = Vec::new();
    for (i, s) in samples.iter().enumerate() {
        match groups.iter_mut().find(|(hw, _)| *hw == s.crop_hw) {
            Some((_, g)) => g.push(i),
            None => groups.push((s.crop_hw, vec![i])),
        }
    }
    groups.into_iter().map(|(_, g)| g).collect()
}
