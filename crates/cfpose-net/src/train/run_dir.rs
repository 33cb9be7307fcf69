//! The run folder: its file names, the `log.jsonl` writer and reader both trainers use, JSON
//! records written atomically, and the checkpoint folder swapped in whole.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

use super::{EpochRecord, Phase};
use crate::{NetError, Result};

/// The run's config file.
pub const CONFIG_FILE: &str = "config.toml";
/// The resume state's folder.
pub const CHECKPOINT_DIR: &str = "checkpoint";
/// The best-so-far weights' folder.
pub const BEST_DIR: &str = "best";
/// The best weights' record inside [`BEST_DIR`].
pub const BEST_RECORD_FILE: &str = "best.json";
/// The log file.
pub const LOG_FILE: &str = "log.jsonl";
/// The training curves.
pub const CURVES_FILE: &str = "curves.png";
/// The resume state inside [`CHECKPOINT_DIR`].
pub(crate) const STATE_FILE: &str = "state.json";
/// The optimiser's moments inside [`CHECKPOINT_DIR`].
pub(crate) const OPTIMISER_FILE: &str = "optimiser.safetensors";
/// The key naming a log record's kind (`step`, `epoch`).
const LOG_KIND_KEY: &str = "kind";

/// A run's `log.jsonl`, opened for appending: one JSON object per line, each with a `kind`.
#[derive(Debug)]
pub struct RunLog {
    path: PathBuf,
    file: fs::File,
}

impl RunLog {
    /// Opens (or creates) `dir/log.jsonl` for appending.
    pub fn open(dir: &Path) -> Result<Self> {
        let path = dir.join(LOG_FILE);
        let file = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|source| NetError::Log {
                path: path.clone(),
                line: None,
                source,
            })?;
        Ok(Self { path, file })
    }

    /// Appends `rec` (a struct, serialised as a JSON object) with `"kind": kind` added.
    pub fn record<T: Serialize>(&mut self, kind: &str, rec: &T) -> Result<()> {
        let err = |path: &Path, source: std::io::Error| NetError::Log {
            path: path.to_path_buf(),
            line: None,
            source,
        };
        let mut v = serde_json::to_value(rec).map_err(|e| err(&self.path, e.into()))?;
        if let serde_json::Value::Object(m) = &mut v {
            m.insert(LOG_KIND_KEY.into(), kind.into());
        }
        writeln!(self.file, "{v}").map_err(|e| err(&self.path, e))
    }
}

/// Reads `dir/log.jsonl` records of one kind (tests and tools).
pub fn read_log(dir: &Path, kind: &str) -> Result<Vec<serde_json::Value>> {
    let path = dir.join(LOG_FILE);
    let text = fs::read_to_string(&path).map_err(|source| NetError::Log {
        path: path.clone(),
        line: None,
        source,
    })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| NetError::Log {
            path: path.clone(),
            line: Some(i + 1),
            source: e.into(),
        })?;
        if v.get(LOG_KIND_KEY).and_then(|k| k.as_str()) == Some(kind) {
            out.push(v);
        }
    }
    Ok(out)
}

/// Writes `value` as pretty JSON to `path`, atomically.
pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|source| NetError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(cfpose_data::io::write_atomic(path, text.as_bytes())?)
}

/// Reads a JSON file written by [`write_json`].
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    serde_json::from_str(&text).map_err(|source| NetError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// The checkpoint folder to resume from: `checkpoint/`, or `checkpoint.old/` when a kill fell
/// between the two renames of a swap.
pub(crate) fn checkpoint_dir(dir: &Path) -> Option<PathBuf> {
    [CHECKPOINT_DIR.to_string(), old_checkpoint_name()]
        .into_iter()
        .map(|d| dir.join(d))
        .find(|d| d.join(STATE_FILE).is_file())
}

fn old_checkpoint_name() -> String {
    format!("{CHECKPOINT_DIR}.old")
}

/// The prefix of the folders a checkpoint is written into before it is swapped in.
fn tmp_checkpoint_prefix() -> String {
    format!("{CHECKPOINT_DIR}.tmp-")
}

/// Distinguishes the temporary checkpoint folders of one process.
static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes a new `dir/checkpoint/` by calling `write` on a fresh temporary folder and swapping
/// it in with two renames (the old checkpoint is moved to `checkpoint.old/` first, so a kill
/// at any point leaves one complete checkpoint that [`checkpoint_dir`] finds). The temporary
/// folder's name is unique to this process and call; those a killed session left behind are
/// removed.
pub(crate) fn swap_in_checkpoint(
    dir: &Path,
    write: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    remove_stale_tmp_checkpoints(dir)?;
    let tmp = dir.join(format!(
        "{}{}-{}",
        tmp_checkpoint_prefix(),
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    fs::create_dir(&tmp).map_err(|e| io_err(&tmp, e))?;
    if let Err(e) = write(&tmp) {
        // Best effort: the write's error is the one to report.
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
    let ck = dir.join(CHECKPOINT_DIR);
    let old = dir.join(old_checkpoint_name());
    if old.exists() {
        fs::remove_dir_all(&old).map_err(|e| io_err(&old, e))?;
    }
    if ck.exists() {
        fs::rename(&ck, &old).map_err(|e| io_err(&ck, e))?;
    }
    fs::rename(&tmp, &ck).map_err(|e| io_err(&tmp, e))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(|e| io_err(&old, e))?;
    }
    Ok(())
}

/// Removes temporary checkpoint folders of other (killed) processes: one process trains a run
/// folder at a time.
fn remove_stale_tmp_checkpoints(dir: &Path) -> Result<()> {
    let ours = format!("{}{}-", tmp_checkpoint_prefix(), std::process::id());
    let entries = fs::read_dir(dir).map_err(|e| io_err(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| io_err(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with(&tmp_checkpoint_prefix()) && !name.starts_with(&ours) {
            let path = entry.path();
            fs::remove_dir_all(&path).map_err(|e| io_err(&path, e))?;
        }
    }
    Ok(())
}

/// Draws `dir/`[`CURVES_FILE`]: the training and validation dis of each epoch in `history`.
pub(crate) fn write_curves(dir: &Path, history: &[EpochRecord]) -> Result<()> {
    let h = history;
    if h.is_empty() {
        return Ok(());
    }
    let pts = |f: &dyn Fn(&EpochRecord) -> f64| -> Vec<(f64, f64)> {
        h.iter()
            .map(|r| ((r.epoch + 1) as f64, f(r) * 100.0))
            .collect()
    };
    let series = vec![
        cfpose_data::plot::Series {
            name: "train dis (cm)".into(),
            points: pts(&|r| r.train_dis_m),
        },
        cfpose_data::plot::Series {
            name: "validation dis, estimator (cm)".into(),
            points: pts(&|r| r.val_dis_estimator_m),
        },
        cfpose_data::plot::Series {
            name: "validation dis, refined (cm)".into(),
            points: h
                .iter()
                .filter(|r| r.phase == Phase::Refiner)
                .map(|r| ((r.epoch + 1) as f64, r.val_dis_m * 100.0))
                .collect(),
        },
    ];
    let y_max = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let spec = cfpose_data::plot::ChartSpec {
        title: "cfpose training".into(),
        x_label: "epoch".into(),
        y_label: "mean distance (cm)".into(),
        x_range: (0.0, (h.len() as f64 + 1.0).max(2.0)),
        y_range: (0.0, y_max * 1.05),
    };
    let series: Vec<_> = series
        .into_iter()
        .filter(|s| !s.points.is_empty())
        .collect();
    cfpose_data::plot::write_line_chart(&dir.join(CURVES_FILE), &spec, &series)
        .map_err(NetError::from)
}

/// A file-system error on a run file.
pub(crate) fn io_err(path: &Path, source: std::io::Error) -> NetError {
    NetError::CheckpointIo {
        path: path.to_path_buf(),
        source,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_round_trips_records_by_kind() {
        #[derive(Serialize)]
        struct Rec {
            step: u64,
        }
        let dir = tempfile::tempdir().unwrap();
        let mut log = RunLog::open(dir.path()).unwrap();
        log.record("step", &Rec { step: 1 }).unwrap();
        log.record("epoch", &Rec { step: 2 }).unwrap();
        drop(log);
        // Reopening appends.
        RunLog::open(dir.path())
            .unwrap()
            .record("step", &Rec { step: 3 })
            .unwrap();
        let steps = read_log(dir.path(), "step").unwrap();
        let ids: Vec<u64> = steps.iter().map(|v| v["step"].as_u64().unwrap()).collect();
        assert_eq!(ids, [1, 3]);
        assert_eq!(steps[0]["kind"], "step");
        fs::write(dir.path().join(LOG_FILE), "{}\nnot json\n").unwrap();
        let e = read_log(dir.path(), "step").unwrap_err();
        assert!(
            matches!(e, NetError::Log { line: Some(2), .. }) && e.to_string().contains("line 2"),
            "{e}"
        );
    }

    #[test]
    fn a_checkpoint_swap_replaces_the_folder_and_leaves_no_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        // A folder a killed session left.
        fs::create_dir(dir.path().join(format!("{}1-0", tmp_checkpoint_prefix()))).unwrap();
        for n in [1, 2] {
            swap_in_checkpoint(dir.path(), |tmp| {
                fs::write(tmp.join(STATE_FILE), format!("{n}")).unwrap();
                Ok(())
            })
            .unwrap();
            let names: Vec<String> = fs::read_dir(dir.path())
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            assert_eq!(names, [CHECKPOINT_DIR], "{names:?}");
            let ck = checkpoint_dir(dir.path()).unwrap();
            assert_eq!(
                fs::read_to_string(ck.join(STATE_FILE)).unwrap(),
                n.to_string()
            );
        }
        // A failed write keeps the old checkpoint and removes its temporary folder.
        let e = swap_in_checkpoint(dir.path(), |_| {
            Err(NetError::config("test", "simulated failure"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("simulated"), "{e}");
        let ck = checkpoint_dir(dir.path()).unwrap();
        assert_eq!(fs::read_to_string(ck.join(STATE_FILE)).unwrap(), "2");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
