//! `seg.toml`: what a segmentation weights folder holds besides the weights, i.e. the
//! [`SegNetConfig`] that fixes every shape and the class table (network class index →
//! dataset object id and name, index 0 = background).

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::Result;
use crate::checkpoint::{
    CardFile, card_from_toml, card_to_toml, nested_problem, read_card, validate_card, write_card,
};
use crate::model::SegNetConfig;

/// The card's file name inside a weights folder.
pub const SEG_CARD_FILE: &str = "seg.toml";
/// The network's weights inside a weights folder.
pub const SEG_WEIGHTS_FILE: &str = "segnet.safetensors";
/// The card format this build writes and reads.
pub const SEG_CARD_FORMAT: u32 = 1;
/// Name of class 0.
pub const BACKGROUND_NAME: &str = "background";
/// What `preset` says for a config that is no named preset.
pub const CUSTOM_PRESET: &str = "custom";

/// One network class.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegClass {
    /// The network's class index (equals the position in the table).
    pub index: usize,
    /// The dataset's object id; 0 for the background.
    pub obj_id: u32,
    pub name: String,
}

/// The contents of `seg.toml`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegCard {
    /// [`SEG_CARD_FORMAT`] when written by this build.
    pub format_version: u32,
    /// Where the weights came from (`"cfpose train-seg on data/"`).
    pub source: String,
    /// The preset `config` equals (`small`, `reference`) or `custom`; for the record, the
    /// config alone fixes the shapes.
    pub preset: String,
    pub config: SegNetConfig,
    /// Class 0 is the background; the others are objects.
    pub classes: Vec<SegClass>,
}

impl SegCard {
    /// A card for `config` whose classes are the background followed by `objects`
    /// (`(obj_id, name)`, in network order); `config.num_classes` is set from them.
    pub fn new(
        mut config: SegNetConfig,
        objects: &[(u32, String)],
        source: String,
    ) -> Result<Self> {
        config.num_classes = objects.len() as i64 + 1;
        let classes = std::iter::once((cfpose_data::masks::BACKGROUND, BACKGROUND_NAME.into()))
            .chain(objects.iter().cloned())
            .enumerate()
            .map(|(index, (obj_id, name))| SegClass {
                index,
                obj_id,
                name,
            })
            .collect();
        let card = Self {
            format_version: SEG_CARD_FORMAT,
            source,
            preset: config.preset_name().unwrap_or(CUSTOM_PRESET).into(),
            config,
            classes,
        };
        card.validate()?;
        Ok(card)
    }

    /// Checks the format, the config and the class table.
    pub fn validate(&self) -> Result<()> {
        validate_card(self)
    }

    /// The object id of each class index (0 first, for the background).
    pub fn obj_ids(&self) -> Vec<u32> {
        self.classes.iter().map(|c| c.obj_id).collect()
    }

    /// The class index of an object id (0 for the background), if the network has it.
    pub fn class_index(&self, obj_id: u32) -> Option<usize> {
        self.classes.iter().position(|c| c.obj_id == obj_id)
    }

    /// Parses and validates a card; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        card_from_toml(text, path)
    }

    /// The card as TOML text (validated first).
    pub fn to_toml(&self) -> Result<String> {
        card_to_toml(self)
    }

    /// Reads `dir/seg.toml`.
    pub fn read(dir: &Path) -> Result<Self> {
        read_card(dir)
    }

    /// Writes `dir/seg.toml` atomically (the folder must exist).
    pub fn write(&self, dir: &Path) -> Result<()> {
        write_card(dir, self)
    }
}

impl CardFile for SegCard {
    const FILE: &'static str = SEG_CARD_FILE;
    const FORMAT: u32 = SEG_CARD_FORMAT;

    fn format_version(&self) -> u32 {
        self.format_version
    }

    fn content_problem(&self) -> Option<(String, String)> {
        if let Err(e) = self.config.validate() {
            return Some(nested_problem("config", e));
        }
        if usize::try_from(self.config.num_classes).ok() != Some(self.classes.len()) {
            return Some((
                "classes".into(),
                format!(
                    "{} entries, but config.num_classes is {}",
                    self.classes.len(),
                    self.config.num_classes
                ),
            ));
        }
        let mut seen = HashMap::new();
        for (i, c) in self.classes.iter().enumerate() {
            let field = format!("classes[{i}].obj_id");
            if c.index != i {
                return Some((
                    format!("classes[{i}].index"),
                    format!(
                        "{} (the table must list the classes in index order)",
                        c.index
                    ),
                ));
            }
            match (i, c.obj_id) {
                (0, cfpose_data::masks::BACKGROUND) => {}
                (0, id) => {
                    return Some((
                        field,
                        format!("class 0 is the background (obj_id 0), got {id}"),
                    ));
                }
                (_, cfpose_data::masks::BACKGROUND) => {
                    return Some((field, "0 is the background's id, not an object's".into()));
                }
                _ => {}
            }
            if let Some(j) = seen.insert(c.obj_id, i) {
                return Some((
                    field,
                    format!("{} is also the id of classes[{j}]", c.obj_id),
                ));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn card() -> SegCard {
        SegCard::new(
            SegNetConfig::small(0),
            &[(3, "mug".into()), (7, "can".into())],
            "test".into(),
        )
        .unwrap()
    }

    #[test]
    fn card_round_trips_and_names_bad_fields() {
        let c = card();
        assert_eq!(c.config.num_classes, 3);
        assert_eq!(c.preset, "small");
        assert_eq!(c.obj_ids(), [0, 3, 7]);
        assert_eq!(c.class_index(7), Some(2));
        assert_eq!(c.class_index(4), None);
        let dir = tempfile::tempdir().unwrap();
        c.write(dir.path()).unwrap();
        assert_eq!(SegCard::read(dir.path()).unwrap(), c);

        let text = c.to_toml().unwrap();
        let path = dir.path().join(SEG_CARD_FILE);
        let bad = |from: &str, to: &str| {
            assert!(text.contains(from), "{from} not in\n{text}");
            SegCard::from_toml(&text.replacen(from, to, 1), &path)
                .unwrap_err()
                .to_string()
        };
        let e = bad("base_channels = 16", "base_channels = \"16\"");
        assert!(
            e.contains("seg.toml") && e.contains("config.base_channels"),
            "{e}"
        );
        let e = bad("stages = 4", "stages = 0");
        assert!(e.contains("config.stages"), "{e}");
        let e = bad("num_classes = 3", "num_classes = 4");
        assert!(e.contains("classes: 3 entries"), "{e}");
        let e = bad("obj_id = 7", "obj_id = 3");
        assert!(e.contains("classes[2].obj_id"), "{e}");
        let e = bad("obj_id = 0", "obj_id = 5");
        assert!(e.contains("classes[0].obj_id"), "{e}");
        let e = bad("format_version = 1", "format_version = 9");
        assert!(e.contains("format_version"), "{e}");
        let e = bad("preset = \"small\"", "preset = \"small\"\ncolour = 1");
        assert!(e.contains("colour"), "{e}");
        let e = SegCard::read(&dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("seg.toml"), "{e}");
    }
}
