//! The dataset on disk (the contract in docs/architecture.md): `manifest.json` at the root lists the
//! sequences with their split; each `<seq>/meta.json` records how the sequence was made.
//! Everything is validated on load: paths are relative and stay inside the dataset, splits are
//! known and by object, frame counts match what is on disk.

use crate::atomic::write_atomic;
use crate::error::{Error, Result};
use crate::folder::ImageFolder;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Component, Path, PathBuf};

pub const MANIFEST_VERSION: u32 = 1;
pub const MANIFEST_FILE: &str = "manifest.json";
pub const META_FILE: &str = "meta.json";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
    /// SPADE-2's held-out split: objects, textures and environment maps never used in training.
    Heldout,
}

impl std::str::FromStr for Split {
    type Err = Error;
    fn from_str(s: &str) -> Result<Split> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            "heldout" => Ok(Split::Heldout),
            _ => Err(Error::Invalid(format!(
                "unknown split `{s}` (expected train, val, test or heldout)"
            ))),
        }
    }
}

/// The thesis's material classes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum MaterialClass {
    Metallic,
    Plastic,
    WoodOrganic,
    CeramicStone,
    Other,
}

impl MaterialClass {
    pub const ALL: [MaterialClass; 5] = [
        MaterialClass::Metallic,
        MaterialClass::Plastic,
        MaterialClass::WoodOrganic,
        MaterialClass::CeramicStone,
        MaterialClass::Other,
    ];
    pub fn label(self) -> &'static str {
        match self {
            MaterialClass::Metallic => "metallic",
            MaterialClass::Plastic => "plastic",
            MaterialClass::WoodOrganic => "wood/organic",
            MaterialClass::CeramicStone => "ceramic/stone",
            MaterialClass::Other => "other",
        }
    }
}

/// The names manifests use (`wood_organic`), or the labels reports print (`wood/organic`).
impl std::str::FromStr for MaterialClass {
    type Err = Error;
    fn from_str(s: &str) -> Result<MaterialClass> {
        MaterialClass::ALL
            .into_iter()
            .find(|c| c.label() == s || serde_json::to_value(c).is_ok_and(|v| v == s))
            .ok_or_else(|| Error::Invalid("not a material class (metallic, plastic, wood_organic, ceramic_stone, other)".into()))
    }
}

/// Camera-motion bins by total angular displacement of the path, in degrees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum MotionBin {
    #[serde(rename = "<15")]
    Below15,
    #[serde(rename = "15-30")]
    From15To30,
    #[serde(rename = "30-45")]
    From30To45,
    #[serde(rename = ">=45")]
    From45,
}

impl MotionBin {
    pub const ALL: [MotionBin; 4] = [MotionBin::Below15, MotionBin::From15To30, MotionBin::From30To45, MotionBin::From45];

    /// Bin of a displacement; NaN or negative displacements are an error, not a bin.
    pub fn of_degrees(deg: f64) -> Result<MotionBin> {
        if !deg.is_finite() || deg < 0.0 {
            return Err(Error::Invalid(format!(
                "angular displacement {deg} is not a finite, non-negative number of degrees"
            )));
        }
        Ok(if deg < 15.0 {
            MotionBin::Below15
        } else if deg < 30.0 {
            MotionBin::From15To30
        } else if deg < 45.0 {
            MotionBin::From30To45
        } else {
            MotionBin::From45
        })
    }

    pub fn label(self) -> &'static str {
        match self {
            MotionBin::Below15 => "<15",
            MotionBin::From15To30 => "15-30",
            MotionBin::From30To45 => "30-45",
            MotionBin::From45 => ">=45",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GtMode {
    Thesis,
    SameRoughness,
    Passes,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceEntry {
    pub id: String,
    /// Folder of the sequence, relative to the dataset root.
    pub path: String,
    pub split: Split,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// Splits are by object: one object never appears in two splits.
    pub object_id: String,
    pub material: MaterialClass,
    /// Total angular displacement of the camera path, degrees.
    pub motion_deg: f64,
    /// SPADE-2's scene family (print, picture, packaging, lacquer, screen, object); absent in
    /// SPADE-mini.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// Glare statistics of the pair (SPADE-2; see [`GlareStats`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glare: Option<GlareStats>,
}

impl SequenceEntry {
    pub fn motion_bin(&self) -> Result<MotionBin> {
        MotionBin::of_degrees(self.motion_deg)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub version: u32,
    /// Identifies the data a model was trained on (recorded in model metadata and results).
    pub dataset_id: String,
    #[serde(default)]
    pub blender_version: Option<String>,
    /// Generator settings, as the generator records them.
    #[serde(default)]
    pub generator: serde_json::Value,
    pub sequences: Vec<SequenceEntry>,
    /// Sequences that could not be made, with the reason (rejected plans, failed renders).
    #[serde(default)]
    pub failures: Vec<Failure>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    pub index: u64,
    pub id: String,
    pub reason: String,
}

/// What makes a manifest invalid (`Manifest::load` and `save` name the file around it).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ManifestError {
    #[error("manifest version {0} is not supported (this build reads version {MANIFEST_VERSION})")]
    Version(u32),
    #[error("sequence id `{0}` appears twice")]
    DuplicateId(String),
    #[error("sequence `{id}`: {path}")]
    Path { id: String, path: PathError },
    #[error("sequence `{0}`: zero frames or zero size")]
    Empty(String),
    #[error("sequence `{id}`: {msg}")]
    Motion { id: String, msg: String },
    #[error("object `{object}` is in two splits ({a:?} and {b:?}); splits must be by object")]
    TwoSplits { object: String, a: Split, b: Split },
}

/// Why a path in a manifest is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("empty path")]
    Empty,
    #[error("path `{0}` leaves the dataset folder (`..`)")]
    LeavesRoot(String),
    #[error("path `{0}` is absolute; paths must be relative to the dataset")]
    Absolute(String),
}

/// A relative path that stays inside its root: no absolute paths, no `..`, not empty.
pub fn check_relative(path: &str) -> std::result::Result<PathBuf, PathError> {
    let p = Path::new(path);
    if path.is_empty() {
        return Err(PathError::Empty);
    }
    for c in p.components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => return Err(PathError::LeavesRoot(path.into())),
            Component::RootDir | Component::Prefix(_) => return Err(PathError::Absolute(path.into())),
        }
    }
    Ok(p.to_path_buf())
}

impl Manifest {
    /// Parse and validate `DIR/manifest.json` (structure only; see `check_files`).
    pub fn load(dataset: impl AsRef<Path>) -> Result<Manifest> {
        let path = dataset.as_ref().join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| Error::format(&path, format!("invalid manifest: {e}")))?;
        m.validate().map_err(|e| Error::format(&path, e.to_string()))?;
        Ok(m)
    }

    pub fn save(&self, dataset: impl AsRef<Path>) -> Result<()> {
        let path = dataset.as_ref().join(MANIFEST_FILE);
        self.validate().map_err(|e| Error::format(&path, e.to_string()))?;
        let text = serde_json::to_string_pretty(self).expect("manifest serializes");
        write_atomic(&path, text.as_bytes())
    }

    pub fn validate(&self) -> std::result::Result<(), ManifestError> {
        if self.version != MANIFEST_VERSION {
            return Err(ManifestError::Version(self.version));
        }
        let mut ids = HashSet::new();
        let mut object_split: HashMap<&str, Split> = HashMap::new();
        for s in &self.sequences {
            if !ids.insert(s.id.as_str()) {
                return Err(ManifestError::DuplicateId(s.id.clone()));
            }
            check_relative(&s.path).map_err(|path| ManifestError::Path { id: s.id.clone(), path })?;
            if s.frames == 0 || s.width == 0 || s.height == 0 {
                return Err(ManifestError::Empty(s.id.clone()));
            }
            s.motion_bin().map_err(|e| ManifestError::Motion {
                id: s.id.clone(),
                msg: e.to_string(),
            })?;
            if let Some(prev) = object_split.insert(&s.object_id, s.split)
                && prev != s.split
            {
                return Err(ManifestError::TwoSplits {
                    object: s.object_id.clone(),
                    a: prev,
                    b: s.split,
                });
            }
        }
        Ok(())
    }

    pub fn split(&self, split: Split) -> impl Iterator<Item = &SequenceEntry> {
        self.sequences.iter().filter(move |s| s.split == split)
    }

    /// Check the files of every sequence against the manifest: specular/ and diffuse/ (and
    /// mask/ when present) hold `frames` frames of the stated size.
    pub fn check_files(&self, dataset: impl AsRef<Path>) -> Result<()> {
        let root = dataset.as_ref();
        for s in &self.sequences {
            let dir = root.join(&s.path);
            for (sub, required) in [("specular", true), ("diffuse", true), ("mask", false)] {
                let d = dir.join(sub);
                if !d.exists() {
                    if required {
                        return Err(Error::format(&d, format!("sequence `{}`: missing {sub}/ folder", s.id)));
                    }
                    continue;
                }
                let f = ImageFolder::open(&d)?;
                if f.len() != s.frames {
                    return Err(Error::format(
                        &d,
                        format!("sequence `{}`: {} frames on disk, manifest says {}", s.id, f.len(), s.frames),
                    ));
                }
                if f.dims() != (s.width, s.height) {
                    return Err(Error::format(
                        &d,
                        format!(
                            "sequence `{}`: frames are {}x{}, manifest says {}x{}",
                            s.id,
                            f.dims().0,
                            f.dims().1,
                            s.width,
                            s.height
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraKey {
    pub frame: u32,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    pub distance: f64,
}

/// Glare of one sequence, measured on the pair and the exact flow before any camera artefact.
/// A pixel is *saturated* when every channel of the 8-bit input is 255 on an object pixel; it is
/// *recoverable within k* when the surface point under it, followed by the exact flow (forward-
/// backward consistent, staying on the object), is unsaturated in some frame within +-k.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GlareStats {
    /// Saturated pixels over object pixels, all frames.
    pub saturated: f64,
    /// Share of the saturated pixels that some frame within +-4 shows unsaturated.
    pub recoverable_4: f64,
    /// The same within +-8.
    pub recoverable_8: f64,
    /// Mean area of a saturated region (4-connected), pixels; 0 without glare.
    pub mean_highlight_px: f64,
    /// Median over saturated pixels of the fewest frames (either direction, up to 16) after
    /// which the camera path shows the surface point unsaturated: how fast the path uncovers what
    /// the glare hides. None without glare or when most of it stays hidden for 16 frames.
    #[serde(default)]
    pub frames_to_uncover: Option<f64>,
}

impl GlareStats {
    /// Recoverable-glare bins (a report's column): no glare (< 1% saturated), then by the share
    /// of the glare that +-8 frames uncover.
    pub fn bin(&self) -> &'static str {
        if self.saturated < 0.01 {
            "no glare"
        } else if self.recoverable_8 < 0.5 {
            "glare, <50% recoverable"
        } else {
            "glare, >=50% recoverable"
        }
    }
    pub const BINS: [&'static str; 3] = ["no glare", "glare, <50% recoverable", "glare, >=50% recoverable"];
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraMeta {
    pub keys: Vec<CameraKey>,
    pub angular_displacement_deg: f64,
    #[serde(default)]
    pub lens_mm: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectMeta {
    pub family: String,
    #[serde(default)]
    pub params: serde_json::Value,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialMeta {
    pub class: MaterialClass,
    #[serde(default)]
    pub params: serde_json::Value,
}

/// `<seq>/meta.json`: everything needed to know (and redo) how a sequence was made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceMeta {
    pub id: String,
    pub seed: u64,
    pub frames: usize,
    pub fps: f64,
    pub width: usize,
    pub height: usize,
    pub object: ObjectMeta,
    pub material: MaterialMeta,
    #[serde(default)]
    pub world: serde_json::Value,
    #[serde(default)]
    pub lights: serde_json::Value,
    pub camera: CameraMeta,
    #[serde(default)]
    pub render: serde_json::Value,
    pub gt_mode: GtMode,
    #[serde(default)]
    pub blender_version: Option<String>,
    #[serde(default)]
    pub timings: serde_json::Value,
    /// The complete scene plan the sequence was rendered from (reproducible from it alone).
    #[serde(default)]
    pub plan: serde_json::Value,
    /// SPADE-2: the scene family, the glare statistics and the camera artefacts applied to the
    /// input (the target is clean); absent in SPADE-mini.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glare: Option<GlareStats>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub artefacts: Option<serde_json::Value>,
}

impl SequenceMeta {
    pub fn load(seq_dir: impl AsRef<Path>) -> Result<SequenceMeta> {
        let path = seq_dir.as_ref().join(META_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let m: SequenceMeta = serde_json::from_str(&text).map_err(|e| Error::format(&path, format!("invalid meta.json: {e}")))?;
        MotionBin::of_degrees(m.camera.angular_displacement_deg).map_err(|e| Error::format(&path, e.to_string()))?;
        Ok(m)
    }

    pub fn save(&self, seq_dir: impl AsRef<Path>) -> Result<()> {
        let text = serde_json::to_string_pretty(self).expect("meta serializes");
        write_atomic(seq_dir.as_ref().join(META_FILE), text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn material_classes_parse_from_manifest_names_and_report_labels() {
        for c in MaterialClass::ALL {
            assert_eq!(c.label().parse::<MaterialClass>().unwrap(), c);
            let name = serde_json::to_value(c).unwrap();
            assert_eq!(name.as_str().unwrap().parse::<MaterialClass>().unwrap(), c);
        }
        assert_eq!("wood_organic".parse::<MaterialClass>().unwrap(), MaterialClass::WoodOrganic);
        let e = "gold".parse::<MaterialClass>().unwrap_err().to_string();
        assert!(e.contains("not a material class") && e.contains("ceramic_stone"), "{e}");
    }

    fn entry(id: &str, path: &str, split: Split, object: &str) -> SequenceEntry {
        SequenceEntry {
            id: id.into(),
            path: path.into(),
            split,
            frames: 2,
            width: 4,
            height: 4,
            object_id: object.into(),
            material: MaterialClass::Plastic,
            motion_deg: 20.0,
            scene: None,
            glare: None,
        }
    }

    fn manifest(seqs: Vec<SequenceEntry>) -> Manifest {
        Manifest {
            version: 1,
            dataset_id: "t".into(),
            blender_version: None,
            generator: serde_json::Value::Null,
            failures: vec![],
            sequences: seqs,
        }
    }

    #[test]
    fn parent_dir_in_a_path_is_refused_naming_the_sequence() {
        let d = tempfile::tempdir().unwrap();
        let text = serde_json::to_string(&manifest(vec![entry("s1", "../elsewhere", Split::Train, "o1")])).unwrap();
        std::fs::write(d.path().join(MANIFEST_FILE), text).unwrap();
        let err = Manifest::load(d.path()).unwrap_err().to_string();
        assert!(
            err.contains("manifest.json") && err.contains("s1") && err.contains("leaves the dataset folder"),
            "{err}"
        );
    }

    #[test]
    fn absolute_paths_and_nested_parent_dirs_are_refused() {
        assert!(check_relative("/etc/passwd").is_err());
        assert!(check_relative("a/../../b").is_err());
        assert!(check_relative("").is_err());
        assert!(check_relative("seq_0001").is_ok());
        assert!(check_relative("./shard/seq_0001").is_ok());
    }

    #[test]
    fn unknown_split_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let text = serde_json::to_string(&manifest(vec![entry("s1", "s1", Split::Train, "o1")]))
            .unwrap()
            .replace("\"train\"", "\"holdout\"");
        std::fs::write(d.path().join(MANIFEST_FILE), text).unwrap();
        let err = Manifest::load(d.path()).unwrap_err().to_string();
        assert!(err.contains("holdout") && err.contains("manifest.json"), "{err}");
    }

    #[test]
    fn an_object_in_two_splits_is_refused() {
        let m = manifest(vec![entry("a", "a", Split::Train, "obj"), entry("b", "b", Split::Test, "obj")]);
        assert!(m.validate().unwrap_err().to_string().contains("two splits"));
    }

    #[test]
    fn frame_count_mismatch_on_disk_is_an_error() {
        use crate::{Frame, image_io};
        let d = tempfile::tempdir().unwrap();
        let m = manifest(vec![entry("s1", "s1", Split::Train, "o1")]);
        for sub in ["specular", "diffuse"] {
            let dir = d.path().join("s1").join(sub);
            std::fs::create_dir_all(&dir).unwrap();
            for i in 1..=2 {
                image_io::write_png(dir.join(format!("{i:04}.png")), &Frame::new(4, 4), image_io::PngDepth::Eight).unwrap();
            }
        }
        m.save(d.path()).unwrap();
        let m = Manifest::load(d.path()).unwrap();
        m.check_files(d.path()).unwrap();
        std::fs::remove_file(d.path().join("s1/diffuse/0002.png")).unwrap();
        let err = m.check_files(d.path()).unwrap_err().to_string();
        assert!(err.contains("1 frames on disk, manifest says 2"), "{err}");
    }

    #[test]
    fn motion_bins_have_half_open_edges() {
        assert_eq!(MotionBin::of_degrees(0.0).unwrap(), MotionBin::Below15);
        assert_eq!(MotionBin::of_degrees(14.999).unwrap(), MotionBin::Below15);
        assert_eq!(MotionBin::of_degrees(15.0).unwrap(), MotionBin::From15To30);
        assert_eq!(MotionBin::of_degrees(30.0).unwrap(), MotionBin::From30To45);
        assert_eq!(MotionBin::of_degrees(45.0).unwrap(), MotionBin::From45);
        assert!(MotionBin::of_degrees(f64::NAN).is_err());
        assert!(MotionBin::of_degrees(-1.0).is_err());
    }
}
