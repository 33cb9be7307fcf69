//! The paper presets' object tables, and the import of DenseFusion's released PyTorch
//! checkpoints (`reference_spec.md` §17) into a [`Bundle`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tch::{Device, Kind, Tensor, nn::VarStore};

use super::tensors::{LoadRules, check_tensors, load_into};
use super::{Bundle, ModelCard, Network, ObjectEntry};
use crate::model::{Fusion, ModelConfig, count_parameters};
use crate::{NetError, Result};

/// The name fragment of the correlation (MMCL) variables, which DenseFusion's checkpoints lack.
pub const MMCL_NAME_FRAGMENT: &str = "mmcl";
/// The leading key segment `torch.nn.DataParallel` adds when a whole model is wrapped.
pub const DATA_PARALLEL_PREFIX: &str = "module.";

use cfpose_data::MM_PER_M;
/// Names of LineMOD objects 1..=15 (index = id − 1; standard LineMOD numbering, §12.1).
pub use cfpose_data::dataset::linemod::LINEMOD_NAMES;
/// LineMOD object ids in network order (DenseFusion's `objlist`, §12.1).
pub use cfpose_data::dataset::linemod::LINEMOD_OBJ_IDS as LM_OBJ_IDS;
/// Symmetric LineMOD objects by id, eggbox (10) and glue (11) (§12.1), and the model
/// diameters in millimetres in network order (§13.3).
pub use cfpose_data::dataset::linemod::{LINEMOD_DIAMETERS_MM, LINEMOD_SYMMETRIC_OBJ_IDS};
/// YCB-Video classes, 1-based id = position + 1 (`reference_spec.md` §12.1, classes.txt).
pub use cfpose_data::dataset::ycbv::YCBV_CLASSES as YCBV_CLASS_NAMES;
/// Symmetric YCB-Video classes of the reference (§12.1), by object id.
pub use cfpose_data::dataset::ycbv::YCBV_REFERENCE_SYMMETRIC_OBJ_IDS;

/// Decimals of [`LINEMOD_DIAMETERS_MM`] in the spec.
const LM_DIAMETER_DECIMALS_MM: i32 = 8;

/// A spec diameter in metres, rounded to the spec's decimals so that `model.toml` shows the
/// spec's digits (`0.10209865663`, not `0.10209865662999999`).
fn spec_mm_to_m(d_mm: f64) -> f64 {
    let scale = 10f64.powi(LM_DIAMETER_DECIMALS_MM);
    (d_mm * scale).round() / (scale * MM_PER_M)
}

/// The built-in object table of a paper preset: the 21 YCB-Video classes (`paper-ycbv`) or the
/// 13 LineMOD objects (`paper-lm`, with diameters).
pub fn paper_objects(preset: &str) -> Result<Vec<ObjectEntry>> {
    let cfg = ModelConfig::preset(preset)?;
    if cfg == ModelConfig::paper_ycbv() {
        Ok(YCBV_CLASS_NAMES
            .iter()
            .zip(1..)
            .map(|(name, obj_id)| ObjectEntry {
                obj_id,
                name: (*name).to_string(),
                symmetric: YCBV_REFERENCE_SYMMETRIC_OBJ_IDS.contains(&obj_id),
                diameter_m: None,
            })
            .collect())
    } else if cfg == ModelConfig::paper_lm() {
        Ok(LM_OBJ_IDS
            .iter()
            .zip(LINEMOD_DIAMETERS_MM)
            .map(|(&obj_id, d_mm)| ObjectEntry {
                obj_id,
                name: LINEMOD_NAMES[obj_id as usize - 1].to_string(),
                symmetric: LINEMOD_SYMMETRIC_OBJ_IDS.contains(&obj_id),
                diameter_m: Some(spec_mm_to_m(d_mm)),
            })
            .collect())
    } else {
        Err(NetError::config(
            "preset",
            format!("{preset:?} has no built-in object table (paper-ycbv and paper-lm do)"),
        ))
    }
}

/// The card of a paper preset with another fusion variant and its built-in object table.
pub fn paper_card(preset: &str, fusion: Fusion, source: String) -> Result<ModelCard> {
    let config = ModelConfig::preset(preset)?.with_fusion(fusion);
    ModelCard::new(config, paper_objects(preset)?, source)
}

/// What the import of one PyTorch checkpoint did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetImport {
    /// The `.pth` file.
    pub path: PathBuf,
    /// Tensors in the file.
    pub tensors: usize,
    /// Elements of those tensors.
    pub file_elements: i64,
    /// Whether a leading `module.` (a DataParallel-wrapped model) was stripped from every key.
    pub stripped_data_parallel_prefix: bool,
    /// Trainable parameters of the network (the file's plus those kept at init).
    pub parameters: i64,
    /// Variables the file lacks that keep their fresh values (the MMCL ones, λ = 0).
    pub kept_at_init: Vec<String>,
}

/// What [`import_densefusion`] did, per network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportReport {
    /// The estimator's import.
    pub estimator: NetImport,
    /// The refiner's, when one was given.
    pub refiner: Option<NetImport>,
}

/// Builds the networks of `card` on the CPU and fills them from DenseFusion's PyTorch
/// checkpoints (legacy or zip `torch.save` files, key names of `reference_spec.md` §17; a
/// leading `module.` on every key is stripped). Every network variable must be in the file
/// with its shape, except those whose names contain `mmcl` when `card.config.fusion` is a
/// correlation variant: they keep their fresh initialisation, whose λ = 0 makes each MMCL block
/// the identity, so the imported model computes exactly what DenseFusion computes. A tensor of
/// the file with no variable is an error too. `card.has_refiner` is set from `refiner_pth`.
pub fn import_densefusion(
    estimator_pth: &Path,
    refiner_pth: Option<&Path>,
    mut card: ModelCard,
) -> Result<(Bundle, ImportReport)> {
    card.validate()?;
    let allow_mmcl = card.config.fusion != Fusion::DenseFusion;
    let mut estimator = Network::estimator(&card.config, Device::Cpu)?;
    let est_report = import_pth(estimator_pth, &mut estimator.vs, allow_mmcl)?;
    let (refiner, ref_report) = match refiner_pth {
        Some(p) => {
            let mut r = Network::refiner(&card.config, Device::Cpu)?;
            let report = import_pth(p, &mut r.vs, allow_mmcl)?;
            (Some(r), Some(report))
        }
        None => (None, None),
    };
    card.has_refiner = refiner.is_some();
    Ok((
        Bundle {
            card,
            estimator,
            refiner,
        },
        ImportReport {
            estimator: est_report,
            refiner: ref_report,
        },
    ))
}

/// Reads one `.pth`, strips a DataParallel prefix, checks it against `vs` and copies it in.
fn import_pth(path: &Path, vs: &mut VarStore, allow_mmcl: bool) -> Result<NetImport> {
    let raw = crate::pth::load_state_dict(path)?;
    let model_has_prefix = vs
        .variables()
        .keys()
        .any(|k| k.starts_with(DATA_PARALLEL_PREFIX));
    let (tensors, stripped) = strip_data_parallel_prefix(raw, model_has_prefix);
    let allow: &[&str] = if allow_mmcl {
        &[MMCL_NAME_FRAGMENT]
    } else {
        &[]
    };
    let kept_at_init = check_tensors(vs, &tensors, path, allow)?;
    // check_tensors has already refused any other missing name.
    let rules = LoadRules {
        allow_missing: &[MMCL_NAME_FRAGMENT],
        ignore_unexpected: false,
    };
    load_into(vs, &tensors, path, &rules)?;
    debug_assert!(
        kept_at_init
            .iter()
            .filter(|n| n.contains("lambda"))
            .all(|n| vs
                .variables()
                .get(n)
                .is_some_and(|t| { t.abs().max().to_kind(Kind::Double).double_value(&[]) == 0.0 })),
        "fresh MMCL lambdas must be 0 so the import equals DenseFusion"
    );
    Ok(NetImport {
        path: path.to_path_buf(),
        tensors: tensors.len(),
        file_elements: tensors.values().map(|t| t.numel() as i64).sum(),
        stripped_data_parallel_prefix: stripped,
        parameters: count_parameters(vs),
        kept_at_init,
    })
}

/// Removes a leading `module.` from every key when all keys have one and the model's own
/// names do not start with it (a model wrapped whole in `DataParallel`). The inner
/// `cnn.model.module.` segment of DenseFusion's keys is part of the names and stays.
fn strip_data_parallel_prefix(
    tensors: BTreeMap<String, Tensor>,
    model_has_prefix: bool,
) -> (BTreeMap<String, Tensor>, bool) {
    let all_prefixed =
        !tensors.is_empty() && tensors.keys().all(|k| k.starts_with(DATA_PARALLEL_PREFIX));
    if model_has_prefix || !all_prefixed {
        return (tensors, false);
    }
    let stripped = tensors
        .into_iter()
        .map(|(k, v)| (k[DATA_PARALLEL_PREFIX.len()..].to_string(), v))
        .collect();
    (stripped, true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn paper_tables_follow_the_spec() {
        let y = paper_objects("paper-ycbv").unwrap();
        assert_eq!(y.len(), 21);
        assert_eq!(
            (y[0].obj_id, y[0].name.as_str()),
            (1, "002_master_chef_can")
        );
        assert_eq!((y[20].obj_id, y[20].name.as_str()), (21, "061_foam_brick"));
        let sym: Vec<&str> = y
            .iter()
            .filter(|o| o.symmetric)
            .map(|o| o.name.as_str())
            .collect();
        assert_eq!(
            sym,
            [
                "024_bowl",
                "036_wood_block",
                "051_large_clamp",
                "052_extra_large_clamp",
                "061_foam_brick"
            ]
        );
        let l = paper_objects("paper-lm").unwrap();
        assert_eq!(l.len(), 13);
        let ids: Vec<u32> = l.iter().map(|o| o.obj_id).collect();
        assert_eq!(ids, [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]);
        let sym: Vec<(u32, &str)> = l
            .iter()
            .filter(|o| o.symmetric)
            .map(|o| (o.obj_id, o.name.as_str()))
            .collect();
        assert_eq!(sym, [(10, "eggbox"), (11, "glue")]);
        assert_eq!(l[0].diameter_m, Some(0.102_098_656_63));
        assert!(l[12].diameter_m.unwrap() > 0.2);
        assert!(paper_objects("small").is_err());
        let card = paper_card("paper-lm", Fusion::V2, "t".into()).unwrap();
        assert_eq!(card.symmetric_classes(), [7, 8]);
        assert_eq!(card.class_index(15), Some(12));
        assert_eq!(card.class_index(3), None);
    }

    #[test]
    fn data_parallel_prefix_is_stripped_only_when_every_key_has_it() {
        let t = || Tensor::zeros([1], (Kind::Float, Device::Cpu));
        let m: BTreeMap<String, Tensor> = [
            ("module.cnn.model.module.x".to_string(), t()),
            ("module.feat.y".to_string(), t()),
        ]
        .into_iter()
        .collect();
        let (s, yes) = strip_data_parallel_prefix(m, false);
        assert!(yes);
        assert_eq!(
            s.keys().collect::<Vec<_>>(),
            ["cnn.model.module.x", "feat.y"]
        );
        let (s, yes) = strip_data_parallel_prefix(s, false);
        assert!(!yes, "the inner module. segment stays");
        assert!(s.contains_key("cnn.model.module.x"));
        let m: BTreeMap<String, Tensor> = [("module.a".to_string(), t())].into_iter().collect();
        assert!(!strip_data_parallel_prefix(m, true).1);
    }
}
