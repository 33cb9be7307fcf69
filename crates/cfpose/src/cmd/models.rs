//! `cfpose models`: a BOP `models/` folder (mm PLYs with normals, UVs and textures,
//! `models_info.json`, `names.json`) from a folder of textured meshes of real objects
//! (issue 13, "Objects from meshes"); `cfpose synth --objects OUT` renders it.

use std::path::PathBuf;

use super::args::OVERWRITE_ALIAS;
use anyhow::Context;
use cfpose_data::MM_PER_M;
use cfpose_data::model_set::{self, ModelSetConfig, UnitChoice};
use clap::Args;

#[derive(Debug, Args)]
pub struct ModelsArgs {
    /// Folder with one sub-folder per object (`textured.obj` + MTL + texture, or a `.ply`),
    /// or a flat folder of `.obj`/`.ply` files; names are the folder names or file stems.
    #[arg(long)]
    pub from: PathBuf,
    /// Optional `name tx ty tz` lines (metres, `p_model = p_mesh + t`; `#` comments, extra
    /// columns ignored), e.g. `ycb_textured/to_ycbv_frame.txt`.
    #[arg(long)]
    pub transforms: Option<PathBuf>,
    /// Optional class names, one per line; id = 1-based line (DenseFusion's
    /// `ycb_classes.txt`). Default: ids 1.. in sorted name order.
    #[arg(long)]
    pub ids: Option<PathBuf>,
    /// Unit of the mesh files: m, cm, mm, or auto (from the bounding-box diagonals).
    #[arg(long, default_value = "auto", value_parser = parse_unit_choice)]
    pub unit: UnitChoice,
    /// Symmetric object ids, comma-separated (`--symmetric ''` for none). Default: YCB-Video's
    /// when the ids are the YCB-Video classes, else none.
    #[arg(long, value_parser = parse_ids)]
    pub symmetric: Option<ObjIds>,
    /// Output `models/` folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing non-empty output folder.
    #[arg(long, alias = OVERWRITE_ALIAS)]
    pub overwrite: bool,
}

fn parse_unit_choice(s: &str) -> Result<UnitChoice, String> {
    s.parse()
}

/// A comma-separated list of object ids (one clap value, so `Option` means "not given").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjIds(pub Vec<u32>);

fn parse_ids(s: &str) -> Result<ObjIds, String> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<u32>()
                .map_err(|_| format!("{t:?} is not an object id"))
        })
        .collect::<Result<_, _>>()
        .map(ObjIds)
}

pub fn run(args: &ModelsArgs) -> anyhow::Result<()> {
    let cfg = ModelSetConfig {
        source: args.from.clone(),
        transforms: args.transforms.clone(),
        ids: args.ids.clone(),
        unit: args.unit,
        symmetric_obj_ids: args.symmetric.as_ref().map(|ids| ids.0.clone()),
        overwrite: args.overwrite,
    };
    let s = model_set::build_model_set(&cfg, &args.out)
        .with_context(|| format!("building models from {}", args.from.display()))?;
    println!(
        "{:>4}  {:<24} {:>8} {:>8} {:>12}  {:<7} {:<18} repairs",
        "id", "name", "vertices", "faces", "diameter_mm", "texture", "symmetric"
    );
    for m in &s.models {
        let repairs = if m.non_manifold_edges > 0 {
            format!("{}; {} non-manifold edges", m.repairs, m.non_manifold_edges)
        } else {
            m.repairs.to_string()
        };
        println!(
            "{:>4}  {:<24} {:>8} {:>8} {:>12.1}  {:<7} {:<18} {repairs}",
            m.obj_id,
            m.name,
            m.vertices,
            m.faces,
            m.diameter_m * MM_PER_M,
            if m.textured { "yes" } else { "no" },
            m.symmetry.to_string(),
        );
    }
    let repaired = s.models.iter().filter(|m| !m.repairs.is_empty()).count();
    let textured = s.models.iter().filter(|m| m.textured).count();
    let symmetric = s
        .models
        .iter()
        .filter(|m| m.symmetries.is_symmetric())
        .count();
    println!(
        "{} models ({} textured, {} symmetric, {} repaired) in {}, unit {:?} ({}), {:.1} s",
        s.models.len(),
        textured,
        symmetric,
        repaired,
        s.out.display(),
        s.unit,
        if s.unit_detected {
            "detected"
        } else {
            "stated"
        },
        s.seconds
    );
    Ok(())
}
