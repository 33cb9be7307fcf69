//! `cfpose.train`, `cfpose.run_config`, `cfpose.init_weights` and `cfpose.synth`: the trainer
//! and the generator `cfpose train` and `cfpose synth` run.

use std::collections::BTreeMap;
use std::path::PathBuf;

use cfpose_data::mesh::LengthUnit;
use cfpose_data::synth::realism::{YCBV_DISTANCE_M, YCBV_SIZE};
use cfpose_data::synth::{self, CameraPreset, OutputMode, Placement, SensorConfig, SynthConfig};
use cfpose_net::checkpoint::{self, Bundle, ModelCard, ObjectEntry};
use cfpose_net::model::Fusion;
use cfpose_net::preset::Preset;
use cfpose_net::train::{RunConfig, StopReason, TrainEvent, TrainObserver, Trainer};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays;
use crate::errors::{self, Result};
use crate::estimator::device;

/// Progress lines per epoch on stderr.
const STEP_LINES_PER_EPOCH: usize = 10;

/// The config `cfpose.train` starts from: `preset`'s network with `fusion` on `dataset`, the
/// default schedule (a dict of `RunConfig`'s fields: `preset`, `model`, `train`, `data`; edit
/// and pass it to `train`).
#[pyfunction]
#[pyo3(signature = (dataset, *, preset = "small", fusion = "v2"))]
pub fn run_config<'py>(
    py: Python<'py>,
    dataset: PathBuf,
    preset: &str,
    fusion: &str,
) -> Result<Bound<'py, PyAny>> {
    let preset: Preset = preset.parse()?;
    let fusion: Fusion = fusion.parse()?;
    let cfg = RunConfig::from_preset(preset, fusion, dataset);
    let v = serde_json::to_value(&cfg).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arrays::from_json(py, &v)?)
}

/// A `RunConfig` from a dict (its field paths name a bad field) or a `config.toml` path.
fn parse_config(obj: &Bound<'_, PyAny>) -> Result<RunConfig> {
    if let Ok(path) = obj.extract::<PathBuf>() {
        let text =
            std::fs::read_to_string(&path).map_err(|e| cfpose_data::DataError::io(&path, e))?;
        return Ok(RunConfig::from_toml(&text, &path)?);
    }
    if obj.cast::<PyDict>().is_err() {
        return Err(PyTypeError::new_err(
            "config: expected a dict (cfpose.run_config(...)) or a path to a config.toml",
        )
        .into());
    }
    let v = arrays::to_json(obj, "config")?;
    let cfg: RunConfig = serde_path_to_error::deserialize(v)
        .map_err(|e| errors::invalid(format!("config: {}: {}", e.path(), e.inner())))?;
    cfg.validate()?;
    Ok(cfg)
}

/// Prints progress on stderr and turns Ctrl-C into a stop after the current step.
#[derive(Debug, Default)]
struct StderrProgress {
    batches: usize,
    /// The KeyboardInterrupt (or other signal exception) that stopped the run.
    interrupt: Option<PyErr>,
}

impl TrainObserver for StderrProgress {
    fn event(&mut self, event: TrainEvent<'_>) {
        match event {
            TrainEvent::EpochStart {
                epoch,
                batches,
                phase,
            } => {
                self.batches = batches;
                let p = phase.name();
                eprintln!("[cfpose] epoch {} {p}: {batches} batches", epoch + 1);
            }
            TrainEvent::Step(r) => {
                let every = self.batches.div_ceil(STEP_LINES_PER_EPOCH).max(1);
                if r.batch % every == 0 || r.batch == r.batches {
                    eprintln!(
                        "[cfpose]   batch {}/{} loss {:.4} dis {:.2} cm {:.1} samples/s",
                        r.batch,
                        r.batches,
                        r.loss,
                        r.dis_m * 100.0,
                        r.samples_per_s
                    );
                }
            }
            TrainEvent::Validating { samples } => {
                eprintln!("[cfpose]   validating on {samples} samples");
            }
            TrainEvent::Epoch(r) => eprintln!("[cfpose] {}", r.summary_line()),
            TrainEvent::Note(s) => eprintln!("[cfpose] {s}"),
        }
    }

    fn interrupted(&mut self) -> bool {
        if self.interrupt.is_none() {
            self.interrupt = Python::attach(|py| py.check_signals().err());
        }
        self.interrupt.is_some()
    }
}

/// Trains the estimator, then the refiner, into `out` (as `cfpose train --out`): `config` a
/// dict from `run_config` or a `config.toml` path; `resume=True` continues the run in `out`
/// from its last checkpoint (`config` is then ignored). Ctrl-C stops after the current step,
/// writes a checkpoint and raises KeyboardInterrupt. Returns the run's summary dict.
#[pyfunction]
#[pyo3(signature = (config, out, *, device = "cpu", resume = false, max_steps = None))]
pub fn train<'py>(
    py: Python<'py>,
    config: Option<&Bound<'py, PyAny>>,
    out: PathBuf,
    device: &str,
    resume: bool,
    max_steps: Option<u64>,
) -> Result<Bound<'py, PyAny>> {
    let dev = self::device(device, 0)?;
    let cfg = match (resume, config.filter(|c| !c.is_none())) {
        (true, _) => None,
        (false, Some(c)) => Some(parse_config(c)?),
        (false, None) => {
            return Err(PyValueError::new_err(
                "config: needed for a new run (or pass resume=True)",
            )
            .into());
        }
    };
    let mut progress = StderrProgress::default();
    let summary = py.detach(|| -> Result<_> {
        let mut trainer = match cfg {
            Some(cfg) => {
                cfpose_net::engine::set_threads(cfg.train.threads);
                Trainer::create(&out, cfg, dev)?
            }
            None => Trainer::resume(&out, dev)?,
        };
        trainer.max_steps = max_steps;
        Ok(trainer.run(&mut progress)?)
    })?;
    if summary.stopped_by == StopReason::Interrupted
        && let Some(e) = progress.interrupt
    {
        eprintln!(
            "[cfpose] interrupted after step {}; the checkpoint in {} resumes it (resume=True)",
            summary.steps,
            out.display()
        );
        return Err(e.into());
    }
    let v = serde_json::to_value(&summary).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arrays::from_json(py, &v)?)
}

/// Writes untrained weights (a fresh estimator and refiner of `preset` with `fusion`, seeded)
/// for the built-in objects, or for `dataset`'s objects, into `out`: a weights folder that
/// `Estimator` and `cfpose predict` load (for trying the API and for tests; train real ones
/// with `train`).
#[pyfunction]
#[pyo3(signature = (out, *, preset = "small", fusion = "v2", dataset = None, seed = 1))]
pub fn init_weights(
    py: Python<'_>,
    out: PathBuf,
    preset: &str,
    fusion: &str,
    dataset: Option<&Bound<'_, crate::dataset::Dataset>>,
    seed: u64,
) -> Result<PathBuf> {
    let preset: Preset = preset.parse()?;
    let fusion: Fusion = fusion.parse()?;
    let (objects, points) = match dataset {
        Some(d) => (
            d.get()
                .inner
                .objects
                .values()
                .map(ObjectEntry::from_info)
                .collect::<Vec<_>>(),
            None,
        ),
        None => {
            // The built-in objects' surface samples, coloured as they are drawn (the
            // printed box through its texture, the others by their vertex colours).
            let points: BTreeMap<u32, cfpose_data::mesh::SurfaceSamples> =
                cfpose_data::objects::builtin_objects()
                    .into_iter()
                    .map(|o| {
                        let p = o.mesh.surface_samples(
                            checkpoint::POINTS_PER_OBJECT,
                            u64::from(o.obj_id),
                            o.texture.as_ref(),
                        );
                        (o.obj_id, p)
                    })
                    .collect();
            (ObjectEntry::builtin(), Some(points))
        }
    };
    let dir = out.clone();
    py.detach(move || -> Result<()> {
        cfpose_net::engine::manual_seed(seed);
        let config = preset
            .model_config()
            .with_fusion(fusion)
            .with_objects(objects.len());
        let card = ModelCard::new(config, objects, format!("cfpose.init_weights(seed={seed})"))?;
        Bundle::new(card, tch::Device::Cpu)?.save(&dir)?;
        if let Some(p) = points {
            checkpoint::save_object_samples(&dir, &p)?;
        }
        Ok(())
    })?;
    Ok(out)
}

fn unit(s: &str) -> PyResult<LengthUnit> {
    s.parse()
        .map_err(|e: String| PyValueError::new_err(format!("unit: {e}")))
}

/// Renders a BOP scenewise RGB-D dataset into `out`, as `cfpose synth` does (same seed, same
/// bytes): `objects` `"builtin"` or a folder of meshes in `unit`; `camera` `"default"` or
/// `"ycbv"`; `plain=True` switches the domain randomisation off. Returns the run's summary.
#[pyfunction]
#[pyo3(name = "synth", signature = (
    out, *, objects = "builtin", unit = "mm", split = "train", scenes = 1, frames = 10,
    seed = 1, size = None, camera = "default", plain = false, ideal_sensor = false,
    objects_per_frame = (3, 6), distractors = (1, 4), free_floating = false,
    overwrite = false, append = false
))]
#[allow(clippy::too_many_arguments)]
pub fn py_synth<'py>(
    py: Python<'py>,
    out: PathBuf,
    objects: &str,
    unit: &str,
    split: &str,
    scenes: u32,
    frames: u32,
    seed: u64,
    size: Option<(u32, u32)>,
    camera: &str,
    plain: bool,
    ideal_sensor: bool,
    objects_per_frame: (usize, usize),
    distractors: (usize, usize),
    free_floating: bool,
    overwrite: bool,
    append: bool,
) -> Result<Bound<'py, PyAny>> {
    let unit = self::unit(unit)?;
    let (preset, (width, height), distance_m) = match camera {
        "default" => {
            let base = SynthConfig::default();
            (
                CameraPreset::Default,
                size.unwrap_or((base.width, base.height)),
                None,
            )
        }
        "ycbv" => match size {
            None => (CameraPreset::Ycbv, YCBV_SIZE, Some(YCBV_DISTANCE_M)),
            Some(s) if s == YCBV_SIZE => (CameraPreset::Ycbv, YCBV_SIZE, Some(YCBV_DISTANCE_M)),
            Some((w, h)) => {
                return Err(PyValueError::new_err(format!(
                    "size: camera \"ycbv\" is calibrated at {}x{}, got {w}x{h}",
                    YCBV_SIZE.0, YCBV_SIZE.1
                ))
                .into());
            }
        },
        other => {
            return Err(PyValueError::new_err(format!(
                "camera: expected \"default\" or \"ycbv\", got {other:?}"
            ))
            .into());
        }
    };
    if overwrite && append {
        return Err(PyValueError::new_err("overwrite and append exclude each other").into());
    }
    let base = SynthConfig {
        width,
        height,
        ..SynthConfig::default()
    }
    .with_camera(preset);
    let cfg = SynthConfig {
        distance_m: distance_m.unwrap_or(base.distance_m),
        scenes,
        frames_per_scene: frames,
        seed,
        split: split.into(),
        objects_per_frame,
        distractors,
        placement: if free_floating {
            Placement::FreeFloating
        } else {
            Placement::Resting
        },
        sensor: if ideal_sensor {
            SensorConfig::ideal()
        } else {
            SensorConfig::default()
        },
        ..base
    };
    let cfg = if plain {
        cfg.without_randomisation()
    } else {
        cfg
    };
    let mode = match (append, overwrite) {
        (true, _) => OutputMode::Append,
        (_, true) => OutputMode::Overwrite,
        _ => OutputMode::Create,
    };
    let objects = objects.to_string();
    let summary = py.detach(move || -> Result<_> {
        let objs = if objects == "builtin" {
            synth::builtin_synth_objects()
        } else {
            synth::load_object_dir(std::path::Path::new(&objects), unit)?
        };
        Ok(synth::generate(&out, &objs, &cfg, mode, &|| {})?)
    })?;
    let d = PyDict::new(py);
    d.set_item("frames", summary.frames)?;
    d.set_item("instances", summary.instances)?;
    d.set_item("mean_visib_fract", summary.mean_visib_fract)?;
    d.set_item("seconds", summary.seconds)?;
    d.set_item("scene_ids", summary.scene_ids)?;
    d.set_item("contact_sheet", summary.contact_sheet)?;
    Ok(d.into_any())
}
