//! [`Scene`]: one variant of a scene file, every part tessellated and placed
//! in the world, one BVH over all triangles, and the geometric queries on it
//! (ray casts against the structure and the ground plane, bounds).
//!
//! Rendering lives in `render`; the change export in `truth`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

use super::bvh::{Aabb, Bvh, TriangleHit};
use super::mesh::{self, Dent, TriMesh};
use super::spec::{MaterialSpec, PartSpec, Presence, SceneSpec, ShapeSpec, TextureSpec};
use super::texture::{ImageTexture, Material, Pattern, name_seed, srgb_to_linear};
use super::{BUILTIN_SCENES, GeoOrigin, Variant, WorldError};

/// A part of a built scene.
#[derive(Clone, Debug)]
pub struct PartInfo {
    /// Name from the scene file.
    pub name: String,
    /// Which variants it belongs to.
    pub presence: Presence,
    /// The change it belongs to, if any (`None` for unchanged parts and for
    /// unlabelled variant-only parts, which form a change of their own named after the part).
    pub change: Option<String>,
    /// Its triangles in the world frame (ENU metres).
    pub mesh: TriMesh,
    pub(crate) material: Material,
    /// Maps world points into the part frame (where procedural textures live).
    pub(crate) part_from_world: Isometry3<f64>,
}

impl PartInfo {
    /// Whether the part differs between the variants (it is in one of them only).
    pub fn is_changed(&self) -> bool {
        self.presence != Presence::Both
    }
}

/// A ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin, metres.
    pub distance_m: f64,
    /// Hit point, world ENU metres.
    pub point: Point3<f64>,
    /// Unit surface normal at the hit, turned to face the ray.
    pub normal: Vector3<f64>,
    /// Index into [`Scene::parts`]; `None` for the ground plane.
    pub part_index: Option<usize>,
}

#[derive(Clone, Debug)]
pub(crate) struct TriangleInfo {
    pub part: u32,
    /// Unit geometric normal (counter-clockwise winding).
    pub normal: Vector3<f64>,
    pub uv: Option<[[f64; 2]; 3]>,
}

/// One variant of a scene, ready to ray-cast and render.
#[derive(Clone, Debug)]
pub struct Scene {
    name: String,
    description: String,
    origin: GeoOrigin,
    variant: Variant,
    source: PathBuf,
    parts: Vec<PartInfo>,
    pub(crate) ground: Material,
    pub(crate) bvh: Bvh,
    pub(crate) triangles: Vec<TriangleInfo>,
}

impl Scene {
    /// A scene shipped in `sim/scenes/` (`"tower"`, `"dog"` or `"chair"`). The
    /// file is compiled in, so this works from any working directory; mesh or
    /// texture files it names are looked up beside the crate's `scenes/` folder.
    pub fn builtin(name: &str, variant: Variant) -> Result<Scene, WorldError> {
        builtin_spec(name)?.build(variant)
    }

    /// Load a scene file and build one variant.
    pub fn load(path: impl AsRef<Path>, variant: Variant) -> Result<Scene, WorldError> {
        SceneSpec::load(path.as_ref())?.build(variant)
    }

    /// Scene name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// One-line description from the scene file.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// Geodetic origin of the local ENU frame.
    pub fn origin(&self) -> GeoOrigin {
        self.origin
    }

    /// Which variant this is.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The scene file it was built from.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// The parts present in this variant.
    pub fn parts(&self) -> &[PartInfo] {
        &self.parts
    }

    /// Number of triangles in the structure.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Bounds of the structure (all parts, not the ground), world ENU metres: `(min, max)`.
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let b = self.bvh.bounds();
        (b.min, b.max)
    }

    /// All parts merged into one world-frame mesh.
    pub fn mesh(&self) -> TriMesh {
        let mut all = TriMesh::default();
        for part in &self.parts {
            all.append(&part.mesh);
        }
        all.uvs = None;
        all
    }

    /// The nearest hit of the ray `origin + t · direction` (t > 0) on the
    /// structure or the ground plane (z = 0, seen from above); `None` when it
    /// escapes to the sky or `direction` is zero or not finite.
    pub fn raycast(&self, origin: &Point3<f64>, direction: &Vector3<f64>) -> Option<Hit> {
        self.trace(origin, direction, f64::INFINITY).map(|(hit, _)| hit)
    }

    /// [`Scene::raycast`] up to `max_m`, with the triangle hit (and its barycentrics) for structure hits.
    pub(crate) fn trace(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        max_m: f64,
    ) -> Option<(Hit, Option<TriangleHit>)> {
        let norm = direction.norm();
        if !(norm.is_finite() && norm > 0.0 && origin.coords.iter().all(|c| c.is_finite())) {
            return None;
        }
        let d = direction / norm;
        let ground_t = if origin.z > 0.0 && d.z < 0.0 { -origin.z / d.z } else { f64::INFINITY };
        let ground_t = if ground_t < max_m { ground_t } else { f64::INFINITY };
        let limit = ground_t.min(max_m);
        if let Some(hit) = self.bvh.closest_hit(origin, &d, 1e-9, limit) {
            let info = &self.triangles[hit.triangle];
            let normal = if info.normal.dot(&d) > 0.0 { -info.normal } else { info.normal };
            let found =
                Hit { distance_m: hit.t, point: origin + d * hit.t, normal, part_index: Some(info.part as usize) };
            return Some((found, Some(hit)));
        }
        ground_t.is_finite().then(|| {
            let mut point = origin + d * ground_t;
            point.z = 0.0;
            (Hit { distance_m: ground_t, point, normal: Vector3::z(), part_index: None }, None)
        })
    }

    /// Whether anything of the structure lies on the segment from `origin` along unit `direction` up to `max_m`.
    pub(crate) fn occluded(&self, origin: &Point3<f64>, direction: &Vector3<f64>, max_m: f64) -> bool {
        self.bvh.any_hit(origin, direction, 1e-9, max_m)
    }
}

/// The parsed file of a built-in scene.
pub fn builtin_spec(name: &str) -> Result<SceneSpec, WorldError> {
    let text = match name {
        "tower" => include_str!("../../scenes/tower.toml"),
        "dog" => include_str!("../../scenes/dog.toml"),
        "chair" => include_str!("../../scenes/chair.toml"),
        _ => return Err(WorldError::UnknownScene { name: name.to_string() }),
    };
    debug_assert!(BUILTIN_SCENES.contains(&name));
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    SceneSpec::parse(text, &dir.join(format!("{name}.toml")), &dir)
}

impl SceneSpec {
    /// Build one variant: the parts in both, plus those of that variant only.
    pub fn build(&self, variant: Variant) -> Result<Scene, WorldError> {
        let mut images: BTreeMap<PathBuf, Arc<ImageTexture>> = BTreeMap::new();
        let mut meshes: BTreeMap<PathBuf, TriMesh> = BTreeMap::new();
        let ground_spec = self.file.ground.clone().unwrap_or(MaterialSpec {
            base_colour: [0.42, 0.47, 0.36],
            texture: Some(TextureSpec::Noise { scale_m: 1.5, amplitude: 0.8, octaves: 7, seed: Some(1) }),
        });
        let ground = self.material("ground", &ground_spec, &mut images)?;
        let mut parts = Vec::new();
        for spec in &self.file.parts {
            let wanted = match spec.variant {
                Presence::Both => true,
                Presence::Reference => variant == Variant::Reference,
                Presence::Damaged => variant == Variant::Damaged,
            };
            if !wanted {
                continue;
            }
            let material_spec = self.file.materials.get(&spec.material).ok_or_else(|| WorldError::Invalid {
                file: self.path.clone(),
                key: format!("part \"{}\".material", spec.name),
                reason: "names no entry of [materials]".into(),
            })?;
            let material = self.material(&spec.name, material_spec, &mut images)?;
            let world_from_part = world_from_part(spec);
            let (local, scale) = self.part_mesh(spec, &mut meshes)?;
            if matches!(material.pattern, Pattern::Image(_)) && local.uvs.is_none() {
                return Err(WorldError::Invalid {
                    file: self.path.clone(),
                    key: format!("materials.{}.texture", spec.material),
                    reason: format!("an image texture needs a mesh with UVs, and part \"{}\" has none", spec.name),
                });
            }
            parts.push(PartInfo {
                name: spec.name.clone(),
                presence: spec.variant,
                change: spec.change.clone(),
                mesh: local.transformed(&world_from_part, &scale),
                material,
                part_from_world: world_from_part.inverse(),
            });
        }
        let mut corners = Vec::new();
        let mut triangles = Vec::new();
        for (index, part) in parts.iter().enumerate() {
            for (k, tri) in part.mesh.triangles.iter().enumerate() {
                let c = part.mesh.corners(k);
                let n = (c[1] - c[0]).cross(&(c[2] - c[0]));
                let norm = n.norm();
                if !(norm.is_finite() && norm > 1e-14) {
                    continue; // degenerate: never hit, and no normal to shade with
                }
                let uv = part.mesh.uvs.as_ref().map(|uvs| tri.map(|i| uvs[i as usize]));
                corners.push(c);
                triangles.push(TriangleInfo { part: index as u32, normal: n / norm, uv });
            }
        }
        Ok(Scene {
            name: self.file.name.clone(),
            description: self.file.description.clone(),
            origin: self.file.origin,
            variant,
            source: self.path.clone(),
            parts,
            ground,
            bvh: Bvh::build(&corners),
            triangles,
        })
    }

    fn material(
        &self,
        owner: &str,
        spec: &MaterialSpec,
        images: &mut BTreeMap<PathBuf, Arc<ImageTexture>>,
    ) -> Result<Material, WorldError> {
        let pattern = match &spec.texture {
            None => Pattern::Plain,
            Some(TextureSpec::Noise { scale_m, amplitude, octaves, seed }) => Pattern::Noise {
                scale_m: *scale_m,
                amplitude: *amplitude,
                octaves: *octaves,
                seed: seed.unwrap_or_else(|| name_seed(owner)),
            },
            Some(TextureSpec::Checker { scale_m, contrast, seed }) => Pattern::Checker {
                scale_m: *scale_m,
                contrast: *contrast,
                seed: seed.unwrap_or_else(|| name_seed(owner)),
            },
            Some(TextureSpec::Image { file }) => {
                let path = self.dir.join(file);
                let texture = match images.get(&path) {
                    Some(t) => t.clone(),
                    None => {
                        let decoded = image::open(&path).map_err(|source| match source {
                            image::ImageError::IoError(source) => WorldError::Read { file: path.clone(), source },
                            source => WorldError::Texture { file: path.clone(), source },
                        })?;
                        let t = Arc::new(ImageTexture::new(&decoded.to_rgb8()));
                        images.insert(path, t.clone());
                        t
                    }
                };
                Pattern::Image(texture)
            }
        };
        Ok(Material { base_linear: spec.base_colour.map(srgb_to_linear), pattern })
    }

    /// The part's mesh in its own frame and the scale to apply before the pose.
    fn part_mesh(
        &self,
        spec: &PartSpec,
        meshes: &mut BTreeMap<PathBuf, TriMesh>,
    ) -> Result<(TriMesh, Vector3<f64>), WorldError> {
        let unit = Vector3::repeat(1.0);
        Ok(match &spec.shape {
            ShapeSpec::Box { size_m } => (mesh::cuboid(&Vector3::from(*size_m)), unit),
            ShapeSpec::Cylinder { radius_m, height_m, segments } => {
                (mesh::cylinder(*radius_m, *height_m, *segments), unit)
            }
            ShapeSpec::Sphere { radius_m, segments } => (mesh::sphere(*radius_m, *segments), unit),
            ShapeSpec::Beam { from_m, to_m, width_m, depth_m, roll_deg } => (
                mesh::beam(
                    &Point3::from(*from_m),
                    &Point3::from(*to_m),
                    *width_m,
                    depth_m.unwrap_or(*width_m),
                    *roll_deg,
                ),
                unit,
            ),
            ShapeSpec::Panel { width_m, height_m, thickness_m, dent, cells } => {
                let dent =
                    dent.as_ref().map(|d| Dent { depth_m: d.depth_m, radius_m: d.radius_m, centre_m: d.centre_m });
                (mesh::panel(*width_m, *height_m, *thickness_m, dent.as_ref(), *cells), unit)
            }
            ShapeSpec::Mesh { file, scale } => {
                let path = self.dir.join(file);
                let loaded = match meshes.get(&path) {
                    Some(m) => m.clone(),
                    None => {
                        let m = super::mesh_io::read_mesh(&path)?;
                        meshes.insert(path, m.clone());
                        m
                    }
                };
                (loaded, Vector3::repeat(*scale))
            }
        })
    }
}

/// The part's pose: swing about the pivot · translation · Rz(yaw)·Ry(pitch)·Rx(roll).
fn world_from_part(spec: &PartSpec) -> Isometry3<f64> {
    let [roll, pitch, yaw] = spec.rotation_deg.map(f64::to_radians);
    let own = Isometry3::from_parts(
        Translation3::from(Vector3::from(spec.position_m)),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    );
    match &spec.swing {
        None => own,
        Some(swing) => {
            let pivot = Vector3::from(swing.pivot_m);
            let axis = Unit::new_normalize(Vector3::from(swing.axis));
            let turn = Rotation3::from_axis_angle(&axis, swing.angle_deg.to_radians());
            let about_pivot = Translation3::from(pivot)
                * Isometry3::from_parts(Translation3::identity(), turn.into())
                * Translation3::from(-pivot);
            about_pivot * own
        }
    }
}

/// Bounds of a mesh (empty box for no vertices).
pub(crate) fn mesh_bounds(mesh: &TriMesh) -> Aabb {
    let mut b = Aabb::empty();
    for p in &mesh.positions {
        b.grow(p);
    }
    b
}
