//! [`Segmenter`]: a SegNet with its class table, loaded from (and saved to) a weights folder,
//! turning frames into label maps and instance masks.

use std::fs;
use std::path::Path;

use cfpose_data::depth_seg::{DepthRefineConfig, refine_labels};
use cfpose_data::masks::{BACKGROUND, InstanceMask, LabelMap, ObjectBox};
use cfpose_data::sample::FrameImages;
use image::RgbImage;
use tch::{Device, Kind, Tensor, nn::VarStore};

use super::card::{SEG_CARD_FILE, SEG_WEIGHTS_FILE, SegCard};
use super::data::image_tensor;
use crate::checkpoint::{load_varstore, save_varstore};
use crate::model::{SegArch, SegNet};
use crate::train::BEST_DIR;
use crate::{NetError, Result};

/// A segmentation network ready to run: its card, variables and device.
#[derive(Debug)]
pub struct Segmenter {
    pub card: SegCard,
    /// The variables, at the root (`conv11.weight`, …).
    pub vs: VarStore,
    pub net: SegNet,
    pub device: Device,
    /// The depth-guided clean-up [`Self::segment`] applies to the network's labels
    /// ([`cfpose_data::depth_seg`]); on by default, `None` gives the network's labels as
    /// they are.
    pub depth_refine: Option<DepthRefineConfig>,
}

impl Segmenter {
    /// A freshly initialised network for `card` (from libtorch's global generator).
    pub fn new(card: SegCard, device: Device) -> Result<Self> {
        card.validate()?;
        let vs = VarStore::new(device);
        let net = SegNet::new(&vs.root(), &card.config)?;
        Ok(Self {
            card,
            vs,
            net,
            device,
            depth_refine: Some(DepthRefineConfig::default()),
        })
    }

    /// Loads a weights folder: its `best/` when it has one (a `train-seg` run), otherwise
    /// `dir` itself. `seg.toml` builds the network and `segnet.safetensors` must hold exactly
    /// its variables with their shapes; a missing file, a bad field or a tensor of another
    /// shape is an error naming the file.
    pub fn load(dir: &Path, device: Device) -> Result<Self> {
        let best = dir.join(BEST_DIR);
        let from = if best.join(SEG_CARD_FILE).is_file() {
            best
        } else {
            dir.to_path_buf()
        };
        tracing::debug!(weights = %from.display(), "loading segmentation weights");
        let card = SegCard::read(&from)?;
        let mut seg = Self::new(card, device)?;
        load_varstore(&from.join(SEG_WEIGHTS_FILE), &mut seg.vs)?;
        Ok(seg)
    }

    /// Writes `dir/segnet.safetensors`, then `dir/seg.toml`, each atomically (`dir` is
    /// created if needed).
    pub fn save(&self, dir: &Path) -> Result<()> {
        self.card.validate()?;
        fs::create_dir_all(dir).map_err(|source| NetError::CheckpointIo {
            path: dir.to_path_buf(),
            source,
        })?;
        save_varstore(&dir.join(SEG_WEIGHTS_FILE), &self.vs)?;
        self.card.write(dir)
    }

    /// Class logits of normalised frames [B, 3, H, W] → [B, C, H, W] (eval mode, no
    /// gradient).
    pub fn logits(&self, img: &Tensor) -> Result<Tensor> {
        tch::no_grad(|| self.net.forward_t(&img.to_device(self.device), false))
    }

    /// The label map of an RGB image: per pixel the object id of the most likely class
    /// ([`BACKGROUND`] for class 0).
    pub fn segment_rgb(&self, rgb: &RgbImage) -> Result<LabelMap> {
        if self.card.config.arch == SegArch::Segments {
            return Err(NetError::Input {
                what: "segmentation".into(),
                reason: "the segment classifier needs the frame's depth (Segmenter::segment)"
                    .into(),
            });
        }
        let logits = self.logits(&image_tensor(rgb, self.device))?;
        let classes = logits
            .argmax(1, false)
            .to_kind(Kind::Int64)
            .to_device(Device::Cpu)
            .flatten(0, -1); // [H·W]
        let classes: Vec<i64> = Vec::try_from(classes)?;
        let ids = self.card.obj_ids();
        let labels = classes
            .into_iter()
            .map(|c| usize::try_from(c).ok().and_then(|c| ids.get(c)).copied())
            .collect::<Option<Vec<u32>>>()
            .ok_or_else(|| NetError::Input {
                what: "segmentation".into(),
                reason: "the network gave a class outside its table".into(),
            })?;
        Ok(LabelMap::new(rgb.width(), rgb.height(), labels)?)
    }

    /// Without the depth clean-up: the network's labels as they are (the per-pixel networks;
    /// the segment classifier always works on depth segments, with the default settings when
    /// this is off).
    pub fn without_depth_refine(mut self) -> Self {
        self.depth_refine = None;
        self
    }

    /// The label map of a frame: the network's labels of its RGB, cleaned with its depth
    /// when [`Self::depth_refine`] is set.
    pub fn segment(&self, frame: &FrameImages) -> Result<LabelMap> {
        if self.card.config.arch == SegArch::Segments {
            let cfg = self.depth_refine.clone().unwrap_or_default();
            return super::segments::segment_frame(self, frame, &cfg);
        }
        self.segment_pixels(frame)
    }

    /// [`Self::segment`] and, from the segment classifier, its runner-up map
    /// ([`super::segments::segment_frame_ranked`]); the per-pixel networks give none.
    pub fn segment_ranked(&self, frame: &FrameImages) -> Result<(LabelMap, Option<LabelMap>)> {
        if self.card.config.arch == SegArch::Segments {
            let cfg = self.depth_refine.clone().unwrap_or_default();
            let (labels, runner_up) = super::segments::segment_frame_ranked(self, frame, &cfg)?;
            return Ok((labels, Some(runner_up)));
        }
        Ok((self.segment_pixels(frame)?, None))
    }

    /// A per-pixel network's label map of `frame`, cleaned with its depth when
    /// [`Self::depth_refine`] is set.
    fn segment_pixels(&self, frame: &FrameImages) -> Result<LabelMap> {
        let labels = self.segment_rgb(&frame.rgb)?;
        match &self.depth_refine {
            None => Ok(labels),
            Some(cfg) => {
                let (refined, report) = refine_labels(&labels, &frame.depth_m, cfg)?;
                tracing::debug!(?report, "depth-refined segmentation");
                Ok(refined)
            }
        }
    }

    /// One mask per box, in the boxes' order: the box's pixels that the network labels as the
    /// box's object, or, when those are fewer than `min_pixels`, the box's pixels labelled as
    /// any object; in both cases only pixels with a valid depth. A mask may be empty (nothing
    /// found); the caller decides what to skip.
    pub fn segment_boxes(
        &self,
        frame: &FrameImages,
        boxes: &[ObjectBox],
        min_pixels: usize,
    ) -> Result<Vec<InstanceMask>> {
        let labels = self.segment(frame)?;
        boxes
            .iter()
            .map(|b| Ok(box_mask(&labels, frame, b, min_pixels)?))
            .collect()
    }

    /// [`Self::segment`] split into connected instances of at least `min_pixels` pixels,
    /// largest first ([`LabelMap::instances`]).
    pub fn instances(&self, frame: &FrameImages, min_pixels: usize) -> Result<Vec<InstanceMask>> {
        Ok(self.segment(frame)?.instances(min_pixels))
    }
}

/// The mask [`Segmenter::segment_boxes`] gives for one box of a segmented frame.
pub fn box_mask(
    labels: &LabelMap,
    frame: &FrameImages,
    b: &ObjectBox,
    min_pixels: usize,
) -> cfpose_data::Result<InstanceMask> {
    let (w, h) = (labels.width, labels.height);
    let pick = |accept: &dyn Fn(u32) -> bool| -> Vec<bool> {
        (0..w as usize * h as usize)
            .map(|i| {
                let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
                b.contains(x, y) && accept(labels.labels[i]) && frame.depth_valid(i)
            })
            .collect()
    };
    let mut mask = pick(&|l| l == b.obj_id);
    if mask.iter().filter(|&&m| m).count() < min_pixels {
        mask = pick(&|l| l != BACKGROUND);
    }
    InstanceMask::new(b.obj_id, w, h, mask)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::SegNetConfig;

    fn small(objects: &[(u32, String)]) -> Segmenter {
        let card = SegCard::new(SegNetConfig::small(0), objects, "test".into()).unwrap();
        Segmenter::new(card, Device::Cpu).unwrap()
    }

    #[test]
    fn folders_round_trip_and_load_strictly() {
        let dir = tempfile::tempdir().unwrap();
        let objects = [(4, "mug".to_string()), (9, "can".to_string())];
        let seg = small(&objects);
        seg.save(dir.path()).unwrap();
        let back = Segmenter::load(dir.path(), Device::Cpu).unwrap();
        assert_eq!(back.card, seg.card);
        let rgb = RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 90]));
        let (a, b) = (
            seg.segment_rgb(&rgb).unwrap(),
            back.segment_rgb(&rgb).unwrap(),
        );
        assert_eq!(a, b);
        assert_eq!((a.width, a.height), (64, 48));
        assert!(a.labels.iter().all(|l| [0, 4, 9].contains(l)));

        // The card claims the reference network: the small weights do not fit it.
        let card_path = dir.path().join(SEG_CARD_FILE);
        let mut wrong = seg.card.clone();
        wrong.config = SegNetConfig::reference(3);
        wrong.preset = "reference".into();
        wrong.write(dir.path()).unwrap();
        let e = Segmenter::load(dir.path(), Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(SEG_WEIGHTS_FILE)
                && e.contains(
                    "tensor bn11.weight: the model expects shape [64], the file has [16]"
                )
                && e.contains("missing from the file: bn33.bias"),
            "{e}"
        );
        // Weights of a network with another class count.
        seg.card.write(dir.path()).unwrap();
        small(&objects[..1])
            .save(&dir.path().join("other"))
            .unwrap();
        fs::copy(
            dir.path().join("other").join(SEG_WEIGHTS_FILE),
            dir.path().join(SEG_WEIGHTS_FILE),
        )
        .unwrap();
        let e = Segmenter::load(dir.path(), Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains("conv11d"), "{e}");
        // No weights file, and a card field of the wrong type.
        fs::remove_file(dir.path().join(SEG_WEIGHTS_FILE)).unwrap();
        let e = Segmenter::load(dir.path(), Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains(SEG_WEIGHTS_FILE), "{e}");
        let text = fs::read_to_string(&card_path).unwrap();
        fs::write(&card_path, text.replace("stages = 4", "stages = \"four\"")).unwrap();
        let e = Segmenter::load(dir.path(), Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains("seg.toml") && e.contains("config.stages"), "{e}");
    }

    #[test]
    fn box_masks_prefer_the_object_then_any_object_and_need_depth() {
        // 4×3 frame; ids: object 2 in the box's left part, object 5 on the right.
        let labels = LabelMap::new(4, 3, vec![0, 2, 5, 5, 0, 2, 5, 5, 0, 0, 0, 0]).unwrap();
        let mut depth = vec![1.0f32; 12];
        depth[5] = 0.0; // (1, 1) has no depth
        let frame = FrameImages::new(RgbImage::new(4, 3), depth).unwrap();
        let b = ObjectBox {
            obj_id: 2,
            bbox: [1, 0, 2, 3], // columns 1..3, all rows
        };
        let m = box_mask(&labels, &frame, &b, 1).unwrap();
        let on: Vec<usize> = (0..12).filter(|&i| m.mask[i]).collect();
        assert_eq!(on, [1], "object 2 inside the box, with depth");
        assert_eq!(m.obj_id, 2);
        // Too few pixels of object 2: any object inside the box (column 3 stays out).
        let m = box_mask(&labels, &frame, &b, 2).unwrap();
        let on: Vec<usize> = (0..12).filter(|&i| m.mask[i]).collect();
        assert_eq!(on, [1, 2, 6]);
        // A box over background only gives an empty mask.
        let empty = ObjectBox {
            obj_id: 2,
            bbox: [0, 2, 4, 1],
        };
        assert_eq!(
            box_mask(&labels, &frame, &empty, 1).unwrap().pixel_count(),
            0
        );
    }
}
