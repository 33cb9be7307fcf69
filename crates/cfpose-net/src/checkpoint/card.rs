//! The model card (`model.toml`): what a bundle holds besides its weights, and the TOML
//! card reading and writing that `seg.toml` shares.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::{MODEL_CARD_FILE, MODEL_CARD_FORMAT};
use crate::model::ModelConfig;
use crate::{NetError, Result};

/// One object class of a model: its dataset id and what the loss and the metrics need.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectEntry {
    /// The dataset's own object id (YCB class id, LineMOD / BOP object id).
    pub obj_id: u32,
    /// A human-readable name (`"024_bowl"`, `"ape"`).
    pub name: String,
    /// Whether the loss and evaluation use ADD-S for it.
    pub symmetric: bool,
    /// Model diameter in metres, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diameter_m: Option<f64>,
}

impl ObjectEntry {
    /// The table of the built-in objects (`cfpose_data::objects`, ids 1..=9), symmetric where
    /// they have a symmetry.
    pub fn builtin() -> Vec<Self> {
        cfpose_data::objects::builtin_objects()
            .into_iter()
            .map(|o| Self {
                obj_id: o.obj_id,
                name: o.name.to_string(),
                symmetric: !(o.symmetries.discrete.is_empty()
                    && o.symmetries.continuous.is_empty()),
                diameter_m: Some(cfpose_data::synth::model_diameter(&o.mesh.vertices_m)),
            })
            .collect()
    }

    /// The entry of a dataset's object (its id, name, ADD-S flag and diameter).
    pub fn from_info(info: &cfpose_data::ObjectInfo) -> Self {
        Self {
            obj_id: info.obj_id,
            name: info.name.clone(),
            symmetric: info.symmetric,
            diameter_m: Some(info.diameter_m),
        }
    }
}

/// What `model.toml` holds: everything needed to rebuild the networks of a bundle and to map
/// their class indices to dataset objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// [`MODEL_CARD_FORMAT`] when written by this build.
    pub format_version: u32,
    /// Where the weights came from (`"imported from DenseFusion: pose_model.pth"`, a run name).
    pub source: String,
    /// Whether the bundle holds [`super::REFINER_FILE`]; [`super::Bundle::save`] sets it.
    pub has_refiner: bool,
    /// The architecture; fixes every tensor shape.
    pub config: ModelConfig,
    /// The object classes; the network class index is the position in this list.
    pub objects: Vec<ObjectEntry>,
}

impl ModelCard {
    /// A card of the current format (no refiner yet), checked with [`ModelCard::validate`].
    pub fn new(config: ModelConfig, objects: Vec<ObjectEntry>, source: String) -> Result<Self> {
        let card = Self {
            format_version: MODEL_CARD_FORMAT,
            source,
            has_refiner: false,
            config,
            objects,
        };
        card.validate()?;
        Ok(card)
    }

    /// Checks the format version, the config ([`ModelConfig::validate`]) and that the object
    /// table has `num_objects` entries with distinct ids and positive diameters.
    pub fn validate(&self) -> Result<()> {
        validate_card(self)
    }

    /// The network class index of a dataset object id.
    pub fn class_index(&self, obj_id: u32) -> Option<usize> {
        self.objects.iter().position(|o| o.obj_id == obj_id)
    }

    /// The class indices of the symmetric objects, ascending.
    pub fn symmetric_classes(&self) -> Vec<usize> {
        self.objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.symmetric)
            .map(|(i, _)| i)
            .collect()
    }

    /// Parses and validates a card from TOML text; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        card_from_toml(text, path)
    }

    /// The card as TOML text (validated first).
    pub fn to_toml(&self) -> Result<String> {
        card_to_toml(self)
    }

    /// Reads `dir/model.toml`.
    pub fn read(dir: &Path) -> Result<Self> {
        read_card(dir)
    }

    /// Writes `dir/model.toml` atomically (the folder must exist).
    pub fn write(&self, dir: &Path) -> Result<()> {
        write_card(dir, self)
    }
}

impl CardFile for ModelCard {
    const FILE: &'static str = MODEL_CARD_FILE;
    const FORMAT: u32 = MODEL_CARD_FORMAT;

    fn format_version(&self) -> u32 {
        self.format_version
    }

    fn content_problem(&self) -> Option<(String, String)> {
        if let Err(e) = self.config.validate() {
            return Some(nested_problem("config", e));
        }
        let n = self.config.num_objects;
        if usize::try_from(n).ok() != Some(self.objects.len()) {
            return Some((
                "objects".into(),
                format!(
                    "{} entries, but config.num_objects is {n}",
                    self.objects.len()
                ),
            ));
        }
        let mut seen = HashMap::new();
        for (i, o) in self.objects.iter().enumerate() {
            if let Some(j) = seen.insert(o.obj_id, i) {
                return Some((
                    format!("objects[{i}].obj_id"),
                    format!("{} is also the id of objects[{j}]", o.obj_id),
                ));
            }
            if let Some(d) = o.diameter_m
                && !(d.is_finite() && d > 0.0)
            {
                return Some((
                    format!("objects[{i}].diameter_m"),
                    format!("must be positive metres, got {d}"),
                ));
            }
        }
        None
    }
}

// ---------------------------------------------------------------------------------------------
// Reading and writing cards (`model.toml` here, `seg.toml` in `crate::seg::card`).

/// A TOML card that sits in a weights folder under a fixed name and checks itself after
/// parsing.
pub(crate) trait CardFile: Serialize + DeserializeOwned {
    /// The card's file name inside its folder.
    const FILE: &'static str;
    /// The card format this build writes and reads.
    const FORMAT: u32;

    /// The card's `format_version`.
    fn format_version(&self) -> u32;

    /// The first problem of a card of the current format, as (dotted field, reason).
    fn content_problem(&self) -> Option<(String, String)>;

    /// The first problem of the card: its format version, then its content.
    fn problem(&self) -> Option<(String, String)> {
        let v = self.format_version();
        if v != Self::FORMAT {
            return Some((
                "format_version".into(),
                format!("{v} is not supported (this build reads {})", Self::FORMAT),
            ));
        }
        self.content_problem()
    }
}

/// The card's first problem as a [`NetError::Config`].
pub(crate) fn validate_card<T: CardFile>(card: &T) -> Result<()> {
    card.problem().map_or(Ok(()), |(field, reason)| {
        Err(NetError::Config { field, reason })
    })
}

/// A problem of a nested config (`config.num_points`) from the config's own validation error.
pub(crate) fn nested_problem(prefix: &str, e: NetError) -> (String, String) {
    match e {
        NetError::Config { field, reason } => (format!("{prefix}.{field}"), reason),
        other => (prefix.to_string(), other.to_string()),
    }
}

/// Parses and validates a card from TOML text; errors are [`NetError::ModelCard`] naming
/// `path`, the field and, when parsing, the line.
pub(crate) fn card_from_toml<T: CardFile>(text: &str, path: &Path) -> Result<T> {
    let err = |reason: String| NetError::ModelCard {
        path: path.to_path_buf(),
        reason,
    };
    // Syntax first: then a later error's position is inside well-formed tables.
    if let Err(e) = text.parse::<toml::Table>() {
        return Err(err(describe_toml_error(text, &e, false)));
    }
    let card: T = toml::from_str(text).map_err(|e| err(describe_toml_error(text, &e, true)))?;
    match card.problem() {
        Some((field, reason)) => Err(err(format!("{field}: {reason}"))),
        None => Ok(card),
    }
}

/// The card as TOML text, validated first ([`NetError::Config`] for a bad field).
pub(crate) fn card_to_toml<T: CardFile>(card: &T) -> Result<String> {
    validate_card(card)?;
    toml::to_string(card).map_err(|e| NetError::ModelCard {
        path: T::FILE.into(),
        reason: format!("encoding as TOML: {e}"),
    })
}

/// Reads and validates `dir/`[`CardFile::FILE`].
pub(crate) fn read_card<T: CardFile>(dir: &Path) -> Result<T> {
    let path = dir.join(T::FILE);
    let text = fs::read_to_string(&path).map_err(|source| NetError::CheckpointIo {
        path: path.clone(),
        source,
    })?;
    card_from_toml(&text, &path)
}

/// Writes `dir/`[`CardFile::FILE`] atomically (the folder must exist); an invalid card is
/// refused, naming the file and the field, before anything is written.
pub(crate) fn write_card<T: CardFile>(dir: &Path, card: &T) -> Result<()> {
    let path = dir.join(T::FILE);
    let text = card_to_toml(card).map_err(|e| NetError::ModelCard {
        path: path.clone(),
        reason: match e {
            NetError::Config { field, reason } => format!("{field}: {reason}"),
            other => other.to_string(),
        },
    })?;
    super::tensors::write_file_atomic(&path, |f| f.write_all(text.as_bytes()))
}

/// A one-line reason for a TOML error: the line number and the parser's message, and for an
/// error in well-formed TOML (`with_field`) the dotted field at the error's position, from the
/// key on that line and the table headers above it (for a missing field, the table).
pub(crate) fn describe_toml_error(text: &str, e: &toml::de::Error, with_field: bool) -> String {
    let msg = e.message().trim().replace('\n', " ");
    let Some(span) = e.span() else {
        return msg;
    };
    let before = text.get(..span.start).unwrap_or(text);
    let line_idx = before.matches('\n').count();
    let line_no = line_idx + 1;
    if !with_field {
        return format!("line {line_no}: {msg}");
    }
    let table_only = msg.starts_with("missing field");
    let mut table = String::new();
    let mut array_len: HashMap<String, usize> = HashMap::new();
    let mut key = None;
    for (i, line) in text.lines().enumerate().take(line_idx + 1) {
        let t = line.trim();
        if let Some(name) = t.strip_prefix("[[") {
            let name = name.split("]]").next().unwrap_or("").trim().to_string();
            let n = array_len.entry(name.clone()).or_default();
            table = format!("{name}[{n}]");
            *n += 1;
        } else if let Some(name) = t.strip_prefix('[') {
            table = name.split(']').next().unwrap_or("").trim().to_string();
        } else if i == line_idx
            && !table_only
            && let Some((k, _)) = t.split_once('=')
        {
            key = Some(k.trim().trim_matches('"').to_string());
        }
    }
    let field = match (table.is_empty(), key) {
        (true, None) => String::new(),
        (true, Some(k)) => k,
        (false, None) => table,
        (false, Some(k)) => format!("{table}.{k}"),
    };
    if field.is_empty() && table_only {
        format!("top level: {msg}")
    } else if field.is_empty() {
        format!("line {line_no}: {msg}")
    } else {
        format!("field `{field}` (line {line_no}): {msg}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_errors_name_the_field_and_line() {
        let text = "a = 1\n[config]\nnum_points = \"x\"\n[[objects]]\nobj_id = 1\n[[objects]]\n\
                    obj_id = -3\n";
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Obj {
            obj_id: u32,
        }
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Cfg {
            num_points: String,
        }
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Doc {
            a: i64,
            config: Cfg,
            objects: Vec<Obj>,
        }
        let e = toml::from_str::<Doc>(text).unwrap_err();
        let r = describe_toml_error(text, &e, true);
        assert!(r.contains("field `objects[1].obj_id` (line 7)"), "{r}");
        let text = "a = 1\n[config]\nnum_points = 5\nobjects = []\n";
        let e = toml::from_str::<Doc>(text).unwrap_err();
        let r = describe_toml_error(text, &e, true);
        assert!(
            r.contains("config.num_points") && r.contains("line 3"),
            "{r}"
        );
    }
}
