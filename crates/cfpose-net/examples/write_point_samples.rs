//! Rewrites the surface samples a weights folder keeps (`points.safetensors`, and
//! `point_colours.safetensors` where the dataset's meshes have colours) from a dataset's
//! models, as training writes them now: for runs trained before the colours were kept, so
//! that `--turns` can compare colours with them. The objects must be the weights' own.
//!
//! `cargo run --release -p cfpose-net --example write_point_samples -- DATASET SPLIT WEIGHTS`

use cfpose_data::Dataset;
use cfpose_net::checkpoint::{Bundle, object_surface_samples, save_object_samples};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, root, split, weights] = &args[..] else {
        return Err("usage: write_point_samples DATASET SPLIT WEIGHTS".into());
    };
    let weights = std::path::Path::new(weights);
    let ds = Dataset::open(root.as_ref(), None, split, None)?;
    let card_dir = if weights.join("best").is_dir() {
        weights.join("best")
    } else {
        weights.to_path_buf()
    };
    let bundle = Bundle::load(&card_dir, tch::Device::Cpu)?;
    let theirs: Vec<u32> = bundle.card.objects.iter().map(|o| o.obj_id).collect();
    let ours: Vec<u32> = ds.objects.keys().copied().collect();
    if theirs != ours {
        return Err(format!("the weights know objects {theirs:?}, the dataset {ours:?}").into());
    }
    let samples = object_surface_samples(&ds.objects)?;
    save_object_samples(weights, &samples)?;
    for (id, s) in &samples {
        println!(
            "object {id}: {} points, {}",
            s.points.len(),
            if s.colours.is_some() {
                "with colours"
            } else {
                "no colours"
            }
        );
    }
    Ok(())
}
