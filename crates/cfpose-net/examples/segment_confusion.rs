//! The segment classifier's confusion on a split: each depth segment's GT class (the object
//! covering most of it, else background) against the network's (one crop per segment, not
//! mirrored: the segmenter itself also averages the mirror image).
//!
//! It also counts how often an object segment's GT class is the network's 1st, 2nd or 3rd
//! choice.
//!
//! `cargo run --release -p cfpose-net --example segment_confusion -- DATASET SPLIT WEIGHTS`

use cfpose_data::Dataset;
use cfpose_data::depth_seg::DepthRefineConfig;
use cfpose_net::seg::Segmenter;
use cfpose_net::seg::segments::SegmentFrame;
use rand::SeedableRng;
use tch::{Kind, Tensor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(root), Some(split), Some(weights)) = (args.get(1), args.get(2), args.get(3)) else {
        return Err("usage: segment_confusion DATASET SPLIT WEIGHTS".into());
    };
    let ds = Dataset::open(root.as_ref(), None, split, None)?;
    let seg = Segmenter::load(weights.as_ref(), tch::Device::Cpu)?;
    let ids = seg.card.obj_ids();
    let side = seg.card.config.crop_px;
    let c = ids.len();
    let mut conf = vec![vec![0usize; c]; c];
    // Of the object segments: how often the GT class is the network's k-th choice, k = 1..3.
    let mut rank = [0usize; 4];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    for f in &ds.frames {
        let item =
            SegmentFrame::load(f, &ids, &DepthRefineConfig::default())?.item(None, &mut rng, side);
        let n = item.target.len() as i64;
        if n == 0 {
            continue;
        }
        let x = Tensor::from_slice(&item.image).view([n, 5, i64::from(side), i64::from(side)]);
        let logits = seg.logits(&x)?;
        let pred: Vec<i64> = Vec::try_from(logits.argmax(1, false).to_kind(Kind::Int64))?;
        let order: Vec<i64> = Vec::try_from(
            logits
                .argsort(1, true)
                .to_kind(Kind::Int64)
                .contiguous()
                .view([-1]),
        )?;
        for (k, (&t, &p)) in item.target.iter().zip(&pred).enumerate() {
            conf[t as usize][p as usize] += 1;
            if t != 0 {
                let r = order[k * c..(k + 1) * c]
                    .iter()
                    .position(|&o| o == t)
                    .unwrap_or(c);
                rank[r.min(3)] += 1;
            }
        }
    }
    println!("rows: GT class (obj id), columns: predicted");
    print!("{:>6}", "");
    for id in &ids {
        print!("{id:>6}");
    }
    println!();
    for (t, row) in conf.iter().enumerate() {
        print!("{:>6}", ids[t]);
        for v in row {
            print!("{v:>6}");
        }
        let total: usize = row.iter().sum();
        println!(
            "   acc {:.0} %  (n {total})",
            100.0 * row[t] as f64 / total.max(1) as f64
        );
    }
    let objects: usize = rank.iter().sum();
    println!(
        "object segments whose GT class is the network's 1st / 2nd / 3rd / later choice: \
         {} / {} / {} / {} of {objects}",
        rank[0], rank[1], rank[2], rank[3]
    );
    Ok(())
}
