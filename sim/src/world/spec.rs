//! The scene file format (`sim/scenes/*.toml`, documented in
//! `sim/scenes/README.md`): plain serde data that rejects unknown keys, and
//! its validation. Building geometry from it is `scene`'s job.
//!
//! Every check names the file and the key at fault, with the part or change
//! it belongs to, e.g. `tower.toml: part "leg-ne".shape.width_m: must be a
//! positive number of metres`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{GeoOrigin, WorldError};

/// A whole scene file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Scene name (used in reports and the truth export).
    pub name: String,
    /// One-line description.
    #[serde(default)]
    pub description: String,
    /// Geodetic origin of the local ENU frame (ground level under the structure).
    pub origin: GeoOrigin,
    /// Ground plane appearance (z = 0); a textured grey-green by default.
    #[serde(default)]
    pub ground: Option<MaterialSpec>,
    /// Named materials that parts refer to.
    #[serde(default)]
    pub materials: BTreeMap<String, MaterialSpec>,
    /// The changes between the reference and the damaged variant.
    #[serde(default, rename = "change")]
    pub changes: Vec<ChangeSpec>,
    /// The parts.
    #[serde(rename = "part")]
    pub parts: Vec<PartSpec>,
}

/// A base colour and an optional texture.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// sRGB colour, each channel in [0, 1].
    pub base_colour: [f64; 3],
    /// Texture modulating the base colour (none: flat, a poor target for reconstruction).
    #[serde(default)]
    pub texture: Option<TextureSpec>,
}

/// A texture, by `kind`.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum TextureSpec {
    /// Fractal value noise.
    Noise {
        /// Coarsest feature size, metres.
        scale_m: f64,
        /// Peak-to-peak brightness modulation in [0, 2); default 0.6.
        #[serde(default = "default_amplitude")]
        amplitude: f64,
        /// Octaves, 1–8; default 4.
        #[serde(default = "default_octaves")]
        octaves: u32,
        /// Hash seed; default: derived from the part name.
        #[serde(default)]
        seed: Option<u64>,
    },
    /// A 3-D checkerboard with fine noise on top.
    Checker {
        /// Checker cube edge, metres.
        scale_m: f64,
        /// Brightness contrast in [0, 2); default 0.5.
        #[serde(default = "default_contrast")]
        contrast: f64,
        /// Hash seed of the fine noise; default: derived from the part name.
        #[serde(default)]
        seed: Option<u64>,
    },
    /// A PNG or JPEG image, path relative to the scene file, applied by the mesh's UVs.
    Image {
        /// Image file.
        file: String,
    },
}

fn default_amplitude() -> f64 {
    0.6
}
fn default_octaves() -> u32 {
    4
}
fn default_contrast() -> f64 {
    0.5
}

/// What kind of change a change is (the defect classes of the inspection report).
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ChangeKind {
    /// In the reference only.
    Missing,
    /// Moved or turned, same shape.
    Displaced,
    /// Same place, different shape (a dent, a bend).
    Deformed,
    /// In the damaged variant only.
    Added,
}

/// One declared change.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChangeSpec {
    /// Identifier that parts refer to with `change = "…"`.
    pub id: String,
    /// Kind of change.
    pub kind: ChangeKind,
    /// What happened, for people.
    #[serde(default)]
    pub description: String,
}

/// Which variants a part belongs to.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Presence {
    /// Unchanged: in both.
    #[default]
    Both,
    /// Reference only (removed, or the before-state of a change).
    Reference,
    /// Damaged only (added, or the after-state of a change).
    Damaged,
}

/// One part.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartSpec {
    /// Unique name.
    pub name: String,
    /// Geometry in the part frame.
    pub shape: ShapeSpec,
    /// Name of an entry of `[materials]`.
    pub material: String,
    /// `both` (default), `reference` or `damaged`.
    #[serde(default)]
    pub variant: Presence,
    /// Id of the `[[change]]` this part belongs to (reference/damaged parts only).
    #[serde(default)]
    pub change: Option<String>,
    /// Part origin in the world, metres ENU.
    #[serde(default)]
    pub position_m: [f64; 3],
    /// Roll (about x), pitch (about y), yaw (about z), degrees, applied as Rz·Ry·Rx.
    #[serde(default)]
    pub rotation_deg: [f64; 3],
    /// A further rotation of the placed part about a world pivot (a swung arm).
    #[serde(default)]
    pub swing: Option<SwingSpec>,
}

/// A rotation about an axis through a pivot, applied after the part's own pose.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwingSpec {
    /// Pivot point in the world, metres ENU.
    pub pivot_m: [f64; 3],
    /// Rotation axis in the world (any length but zero).
    pub axis: [f64; 3],
    /// Angle, degrees, right-handed about the axis.
    pub angle_deg: f64,
}

/// A primitive or a mesh, by `kind`, in the part frame.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ShapeSpec {
    /// A box centred on the part origin.
    Box {
        /// Edge lengths along x, y, z, metres.
        size_m: [f64; 3],
    },
    /// A cylinder about z, centred on the part origin.
    Cylinder {
        /// Radius, metres.
        radius_m: f64,
        /// Length along z, metres.
        height_m: f64,
        /// Facets around; default 32.
        #[serde(default = "default_segments")]
        segments: u32,
    },
    /// A sphere centred on the part origin.
    Sphere {
        /// Radius, metres.
        radius_m: f64,
        /// Facets around; default 32.
        #[serde(default = "default_segments")]
        segments: u32,
    },
    /// A rectangular member between two points.
    Beam {
        /// Start, metres in the part frame.
        from_m: [f64; 3],
        /// End, metres in the part frame.
        to_m: [f64; 3],
        /// Width across, metres.
        width_m: f64,
        /// Depth across (default: the width), metres.
        #[serde(default)]
        depth_m: Option<f64>,
        /// Turn about the beam's own axis, degrees.
        #[serde(default)]
        roll_deg: f64,
    },
    /// A flat panel in the x–z plane, front towards +y, optionally dented.
    Panel {
        /// Along x, metres.
        width_m: f64,
        /// Along z, metres.
        height_m: f64,
        /// Along y, metres.
        thickness_m: f64,
        /// A smooth dent in the front face.
        #[serde(default)]
        dent: Option<DentSpec>,
        /// Grid cells per side for a dented panel; default 40.
        #[serde(default = "default_cells")]
        cells: u32,
    },
    /// A mesh file (OBJ, STL or PLY), path relative to the scene file.
    Mesh {
        /// The file.
        file: String,
        /// Uniform scale applied before the pose; default 1.
        #[serde(default = "default_scale")]
        scale: f64,
    },
}

fn default_segments() -> u32 {
    32
}
fn default_cells() -> u32 {
    40
}
fn default_scale() -> f64 {
    1.0
}

/// A smooth dent: depth · ½(1 + cos(π r / R)) inside radius R.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DentSpec {
    /// Deepest push, metres.
    pub depth_m: f64,
    /// Radius, metres.
    pub radius_m: f64,
    /// Centre on the face (x across, z up) from the panel centre, metres; default [0, 0].
    #[serde(default)]
    pub centre_m: [f64; 2],
}

/// A parsed, validated scene file and where it came from (mesh and texture paths are relative to it).
#[derive(Clone, Debug)]
pub struct SceneSpec {
    /// The file (or the built-in name's file) it was read from.
    pub path: PathBuf,
    /// Folder that relative paths in the file start from.
    pub dir: PathBuf,
    /// The contents.
    pub file: SceneFile,
}

impl SceneSpec {
    /// Parse and validate TOML text; `path` names it in errors and `dir` resolves relative files.
    pub fn parse(text: &str, path: &Path, dir: &Path) -> Result<SceneSpec, WorldError> {
        let file: SceneFile = toml::from_str(text)
            .map_err(|e| WorldError::Parse { file: path.to_path_buf(), message: e.to_string().trim().to_string() })?;
        let spec = SceneSpec { path: path.to_path_buf(), dir: dir.to_path_buf(), file };
        spec.validate()?;
        Ok(spec)
    }

    /// Read, parse and validate a scene file.
    pub fn load(path: &Path) -> Result<SceneSpec, WorldError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| WorldError::Read { file: path.to_path_buf(), source })?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        SceneSpec::parse(&text, path, &dir)
    }

    fn invalid(&self, key: String, reason: &str) -> WorldError {
        WorldError::Invalid { file: self.path.clone(), key, reason: reason.to_string() }
    }

    fn validate(&self) -> Result<(), WorldError> {
        let f = &self.file;
        let o = &f.origin;
        if !(-90.0..=90.0).contains(&o.lat_deg) {
            return Err(self.invalid("origin.lat_deg".into(), "must be a latitude in [-90, 90] degrees"));
        }
        if !(-180.0..=180.0).contains(&o.lon_deg) {
            return Err(self.invalid("origin.lon_deg".into(), "must be a longitude in [-180, 180] degrees"));
        }
        if !o.alt_amsl_m.is_finite() {
            return Err(self.invalid("origin.alt_amsl_m".into(), "must be a finite altitude in metres"));
        }
        if let Some(ground) = &f.ground {
            self.check_material("ground", ground)?;
        }
        for (name, material) in &f.materials {
            self.check_material(&format!("materials.{name}"), material)?;
        }
        let mut change_ids = BTreeSet::new();
        for change in &f.changes {
            if !change_ids.insert(change.id.as_str()) {
                return Err(self.invalid(format!("change \"{}\".id", change.id), "is declared twice"));
            }
        }
        if f.parts.is_empty() {
            return Err(self.invalid("part".into(), "the scene needs at least one [[part]]"));
        }
        let mut names = BTreeSet::new();
        for part in &f.parts {
            let key = |k: &str| format!("part \"{}\".{k}", part.name);
            if part.name.is_empty() || !names.insert(part.name.as_str()) {
                return Err(self.invalid(key("name"), "must be a non-empty name used by no other part"));
            }
            if !f.materials.contains_key(&part.material) {
                return Err(self.invalid(key("material"), "names no entry of [materials]"));
            }
            self.check_shape(&part.name, &part.shape)?;
            if !part.position_m.iter().chain(&part.rotation_deg).all(|v| v.is_finite()) {
                return Err(self.invalid(key("position_m / rotation_deg"), "must be finite numbers"));
            }
            if let Some(swing) = &part.swing {
                let axis_norm = swing.axis.iter().map(|a| a * a).sum::<f64>().sqrt();
                if !(axis_norm.is_finite() && axis_norm > 1e-9) {
                    return Err(self.invalid(key("swing.axis"), "must be a non-zero direction"));
                }
                if !swing.angle_deg.is_finite() || !swing.pivot_m.iter().all(|v| v.is_finite()) {
                    return Err(self.invalid(key("swing"), "pivot_m and angle_deg must be finite"));
                }
            }
            match (&part.change, part.variant) {
                (Some(_), Presence::Both) => {
                    return Err(self.invalid(key("change"), "a part in both variants cannot be changed"));
                }
                (Some(id), _) if !change_ids.contains(id.as_str()) => {
                    return Err(self.invalid(key("change"), "names no [[change]] id"));
                }
                _ => {}
            }
        }
        for change in &f.changes {
            let in_variant =
                |v: Presence| f.parts.iter().any(|p| p.change.as_deref() == Some(&change.id) && p.variant == v);
            let (has_ref, has_dmg) = (in_variant(Presence::Reference), in_variant(Presence::Damaged));
            let ok = match change.kind {
                ChangeKind::Missing => has_ref && !has_dmg,
                ChangeKind::Added => has_dmg && !has_ref,
                ChangeKind::Displaced | ChangeKind::Deformed => has_ref && has_dmg,
            };
            if !ok {
                return Err(self.invalid(
                    format!("change \"{}\".kind", change.id),
                    "missing needs reference parts only, added damaged parts only, \
                     displaced and deformed need parts in both variants",
                ));
            }
        }
        Ok(())
    }

    fn check_material(&self, key: &str, m: &MaterialSpec) -> Result<(), WorldError> {
        if !m.base_colour.iter().all(|c| (0.0..=1.0).contains(c)) {
            return Err(self.invalid(format!("{key}.base_colour"), "each channel must be in [0, 1]"));
        }
        match &m.texture {
            Some(TextureSpec::Noise { scale_m, amplitude, octaves, .. }) => {
                positive(self, &format!("{key}.texture.scale_m"), *scale_m)?;
                if !(0.0..2.0).contains(amplitude) {
                    return Err(self.invalid(format!("{key}.texture.amplitude"), "must be in [0, 2)"));
                }
                if !(1..=8).contains(octaves) {
                    return Err(self.invalid(format!("{key}.texture.octaves"), "must be 1 to 8"));
                }
            }
            Some(TextureSpec::Checker { scale_m, contrast, .. }) => {
                positive(self, &format!("{key}.texture.scale_m"), *scale_m)?;
                if !(0.0..2.0).contains(contrast) {
                    return Err(self.invalid(format!("{key}.texture.contrast"), "must be in [0, 2)"));
                }
            }
            Some(TextureSpec::Image { .. }) | None => {}
        }
        Ok(())
    }

    fn check_shape(&self, part: &str, shape: &ShapeSpec) -> Result<(), WorldError> {
        let key = |k: &str| format!("part \"{part}\".shape.{k}");
        match shape {
            ShapeSpec::Box { size_m } => {
                for v in size_m {
                    positive(self, &key("size_m"), *v)?;
                }
            }
            ShapeSpec::Cylinder { radius_m, height_m, segments } => {
                positive(self, &key("radius_m"), *radius_m)?;
                positive(self, &key("height_m"), *height_m)?;
                segments_ok(self, &key("segments"), *segments)?;
            }
            ShapeSpec::Sphere { radius_m, segments } => {
                positive(self, &key("radius_m"), *radius_m)?;
                segments_ok(self, &key("segments"), *segments)?;
            }
            ShapeSpec::Beam { from_m, to_m, width_m, depth_m, roll_deg } => {
                positive(self, &key("width_m"), *width_m)?;
                if let Some(d) = depth_m {
                    positive(self, &key("depth_m"), *d)?;
                }
                let length = from_m.iter().zip(to_m).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                if !(length.is_finite() && length > 1e-6 && roll_deg.is_finite()) {
                    return Err(self.invalid(key("to_m"), "must differ from from_m (a beam needs a length)"));
                }
            }
            ShapeSpec::Panel { width_m, height_m, thickness_m, dent, cells } => {
                positive(self, &key("width_m"), *width_m)?;
                positive(self, &key("height_m"), *height_m)?;
                positive(self, &key("thickness_m"), *thickness_m)?;
                if !(2..=400).contains(cells) {
                    return Err(self.invalid(key("cells"), "must be 2 to 400"));
                }
                if let Some(d) = dent {
                    positive(self, &key("dent.depth_m"), d.depth_m)?;
                    positive(self, &key("dent.radius_m"), d.radius_m)?;
                    if !d.centre_m.iter().all(|v| v.is_finite()) {
                        return Err(self.invalid(key("dent.centre_m"), "must be finite"));
                    }
                }
            }
            ShapeSpec::Mesh { file, scale } => {
                positive(self, &key("scale"), *scale)?;
                if file.is_empty() {
                    return Err(self.invalid(key("file"), "must name a mesh file"));
                }
            }
        }
        Ok(())
    }
}

fn positive(spec: &SceneSpec, key: &str, v: f64) -> Result<(), WorldError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        let unit = if key.ends_with("_m") || key.contains("_m[") { " of metres" } else { "" };
        Err(spec.invalid(key.to_string(), &format!("must be a positive number{unit}")))
    }
}

fn segments_ok(spec: &SceneSpec, key: &str, n: u32) -> Result<(), WorldError> {
    if (3..=512).contains(&n) { Ok(()) } else { Err(spec.invalid(key.to_string(), "must be 3 to 512")) }
}
