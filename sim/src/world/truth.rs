//! Ground truth of the change between a scene's reference and damaged
//! variants: both variants' meshes, the changed parts of each, the change
//! list, and labelling of any point cloud as changed / unchanged by distance
//! to the changed geometry.
//!
//! "Changed" geometry is every part that exists in one variant only (the
//! reference-only parts ∪ the damaged-only parts); the unchanged parts are
//! identical in both. A point is labelled changed when it lies within the
//! tolerance of either variant's changed parts, so a detector is credited
//! both for "something is gone here" and "something new is here".
//!
//! Files written by [`export_truth`] (local ENU metres about the scene origin):
//! `reference.ply`, `damaged.ply`, `changed_reference.ply`,
//! `changed_damaged.ply` (binary little-endian PLY, float x y z + face
//! vertex_indices) and `truth.json`.

use std::path::Path;

use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use super::bvh::Bvh;
use super::mesh::TriMesh;
use super::mesh_io::write_ply;
use super::scene::{Scene, builtin_spec, mesh_bounds};
use super::spec::{ChangeKind, Presence, SceneSpec};
use super::{BUILTIN_SCENES, GeoOrigin, Variant, WorldError};

/// One change, as listed in `truth.json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TruthChange {
    /// Change id from the scene file (or the part name for an unlabelled variant-only part).
    pub id: String,
    /// missing | displaced | deformed | added.
    pub kind: ChangeKind,
    /// What happened.
    pub description: String,
    /// Parts of the reference that this change removes or replaces.
    pub reference_parts: Vec<String>,
    /// Parts of the damaged variant that this change adds or puts in their place.
    pub damaged_parts: Vec<String>,
    /// Area-weighted centroid of the changed surfaces of both variants, ENU metres.
    pub centroid_m: [f64; 3],
    /// Smallest corner of their bounding box, ENU metres.
    pub bbox_min_m: [f64; 3],
    /// Largest corner of their bounding box, ENU metres.
    pub bbox_max_m: [f64; 3],
}

/// Both variants of a scene and what differs between them.
#[derive(Clone, Debug)]
pub struct ChangeTruth {
    /// The reference variant.
    pub reference: Scene,
    /// The damaged variant.
    pub damaged: Scene,
    /// The changes.
    pub changes: Vec<TruthChange>,
    changed: Bvh,
    /// Per variant (reference, damaged): its changed parts and its unchanged parts.
    by_variant: [(Bvh, Bvh); 2],
}

#[derive(Serialize)]
struct TruthFile<'a> {
    scene: &'a str,
    origin: GeoOrigin,
    frame: &'static str,
    files: [&'static str; 4],
    reference_triangles: usize,
    damaged_triangles: usize,
    changed_reference_triangles: usize,
    changed_damaged_triangles: usize,
    changes: &'a [TruthChange],
}

impl ChangeTruth {
    /// From a parsed scene file.
    pub fn from_spec(spec: &SceneSpec) -> Result<ChangeTruth, WorldError> {
        let reference = spec.build(Variant::Reference)?;
        let damaged = spec.build(Variant::Damaged)?;
        let mut groups: Vec<(String, ChangeKind, String)> =
            spec.file.changes.iter().map(|c| (c.id.clone(), c.kind, c.description.clone())).collect();
        for part in &spec.file.parts {
            let kind = match part.variant {
                Presence::Both => continue,
                Presence::Reference => ChangeKind::Missing,
                Presence::Damaged => ChangeKind::Added,
            };
            if part.change.is_none() {
                groups.push((part.name.clone(), kind, String::new()));
            }
        }
        let changes = groups
            .into_iter()
            .map(|(id, kind, description)| {
                let belongs = |p: &&super::PartInfo| p.change.as_deref().unwrap_or(&p.name) == id && p.is_changed();
                let ref_parts: Vec<_> = reference.parts().iter().filter(belongs).collect();
                let dmg_parts: Vec<_> = damaged.parts().iter().filter(belongs).collect();
                let mut mesh = TriMesh::default();
                for p in ref_parts.iter().chain(&dmg_parts) {
                    mesh.append(&p.mesh);
                }
                let bounds = mesh_bounds(&mesh);
                TruthChange {
                    id,
                    kind,
                    description,
                    reference_parts: ref_parts.iter().map(|p| p.name.clone()).collect(),
                    damaged_parts: dmg_parts.iter().map(|p| p.name.clone()).collect(),
                    centroid_m: area_centroid(&mesh).into(),
                    bbox_min_m: bounds.min.into(),
                    bbox_max_m: bounds.max.into(),
                }
            })
            .collect();
        let mut changed_corners = Vec::new();
        for scene in [&reference, &damaged] {
            for part in scene.parts().iter().filter(|p| p.is_changed()) {
                changed_corners.extend((0..part.mesh.triangles.len()).map(|k| part.mesh.corners(k)));
            }
        }
        let split = |scene: &Scene| {
            let corners = |changed: bool| -> Vec<_> {
                scene
                    .parts()
                    .iter()
                    .filter(|p| p.is_changed() == changed)
                    .flat_map(|p| (0..p.mesh.triangles.len()).map(|k| p.mesh.corners(k)))
                    .collect()
            };
            (Bvh::build(&corners(true)), Bvh::build(&corners(false)))
        };
        let by_variant = [split(&reference), split(&damaged)];
        Ok(ChangeTruth { reference, damaged, changes, changed: Bvh::build(&changed_corners), by_variant })
    }

    /// A built-in scene (`tower`, `dog`, `chair`).
    pub fn builtin(name: &str) -> Result<ChangeTruth, WorldError> {
        ChangeTruth::from_spec(&builtin_spec(name)?)
    }

    /// A scene file.
    pub fn load(path: &Path) -> Result<ChangeTruth, WorldError> {
        ChangeTruth::from_spec(&SceneSpec::load(path)?)
    }

    /// A built-in name, or else a path to a scene file.
    pub fn resolve(scene_name_or_path: &str) -> Result<ChangeTruth, WorldError> {
        if BUILTIN_SCENES.contains(&scene_name_or_path) {
            ChangeTruth::builtin(scene_name_or_path)
        } else {
            ChangeTruth::load(Path::new(scene_name_or_path))
        }
    }

    /// The reference-only parts, merged.
    pub fn changed_reference_mesh(&self) -> TriMesh {
        changed_mesh(&self.reference)
    }

    /// The damaged-only parts, merged.
    pub fn changed_damaged_mesh(&self) -> TriMesh {
        changed_mesh(&self.damaged)
    }

    /// Distance from a point to the nearest changed surface (either variant), if within `max_m`.
    pub fn distance_to_change_m(&self, point: &Point3<f64>, max_m: f64) -> Option<f64> {
        self.changed.nearest_distance_m(point, max_m)
    }

    /// For each point (ENU metres), whether it lies within `tolerance_m` of the changed geometry.
    pub fn label_points(&self, points: &[Point3<f64>], tolerance_m: f64) -> Vec<bool> {
        let tolerance_m = if tolerance_m.is_finite() { tolerance_m.max(0.0) } else { 0.0 };
        points.par_iter().map(|p| self.changed.nearest_distance_m(p, tolerance_m).is_some()).collect()
    }

    /// For each point of a model of `variant` (ENU metres), whether it
    /// shows a change: the surface of that variant nearest to it, within
    /// `max_m`, is a changed part, and the other variant has no surface
    /// within `min_change_m` of the point's foot on it (the part's point
    /// nearest to it). Unlike [`ChangeTruth::label_points`], a
    /// point on an unchanged surface next to a change (where a removed part
    /// was attached) and a point of a replaced part that the replacement
    /// still covers (the flat rim of a dented panel, the pivot of a swung
    /// arm) stay unchanged: no comparison of the two variants could see a
    /// difference there, nor can it for a noisy point off such a covered
    /// face (the foot decides, not the noisy sample). A noisy point off an
    /// uncovered face of a changed part within `max_m` counts as changed;
    /// points farther than `max_m` from every surface (floaters) do not.
    pub fn label_variant_points(
        &self,
        variant: Variant,
        points: &[Point3<f64>],
        max_m: f64,
        min_change_m: f64,
    ) -> Vec<bool> {
        let clean = |m: f64| if m.is_finite() { m.max(0.0) } else { 0.0 };
        let (max_m, min_change_m) = (clean(max_m), clean(min_change_m));
        let (own, other) = match variant {
            Variant::Reference => (&self.by_variant[0], &self.by_variant[1]),
            Variant::Damaged => (&self.by_variant[1], &self.by_variant[0]),
        };
        points
            .par_iter()
            .map(|p| {
                let foot = match (own.0.nearest_point(p, max_m), own.1.nearest_distance_m(p, max_m)) {
                    (Some((foot, c)), Some(u)) if c < u => foot,
                    (Some((foot, _)), None) => foot,
                    _ => return false,
                };
                // The surface point the sample stands for, not the noisy
                // sample itself, decides: a point a few centimetres off a
                // changed part's face that the other variant shares (the
                // lower half of a lengthened post) is noise of an unchanged
                // surface, however far its noise carries it from the other
                // variant.
                other.0.nearest_distance_m(&foot, min_change_m).is_none()
                    && other.1.nearest_distance_m(&foot, min_change_m).is_none()
            })
            .collect()
    }

    /// Write the four PLY files and `truth.json` into `dir` (created if missing).
    pub fn write(&self, dir: &Path) -> Result<(), WorldError> {
        std::fs::create_dir_all(dir).map_err(|source| WorldError::Write { file: dir.to_path_buf(), source })?;
        let name = self.reference.name();
        let meshes = [
            ("reference.ply", self.reference.mesh(), "reference variant"),
            ("damaged.ply", self.damaged.mesh(), "damaged variant"),
            ("changed_reference.ply", self.changed_reference_mesh(), "reference-only parts"),
            ("changed_damaged.ply", self.changed_damaged_mesh(), "damaged-only parts"),
        ];
        for (file, mesh, what) in &meshes {
            let comment = format!("twinspect-sim scene {name}: {what}, local ENU metres");
            write_ply(&dir.join(file), mesh, &comment)?;
        }
        let summary = TruthFile {
            scene: name,
            origin: self.reference.origin(),
            frame: "local ENU metres about origin (x east, y north, z up; ground at z = 0)",
            files: ["reference.ply", "damaged.ply", "changed_reference.ply", "changed_damaged.ply"],
            reference_triangles: meshes[0].1.triangles.len(),
            damaged_triangles: meshes[1].1.triangles.len(),
            changed_reference_triangles: meshes[2].1.triangles.len(),
            changed_damaged_triangles: meshes[3].1.triangles.len(),
            changes: &self.changes,
        };
        let path = dir.join("truth.json");
        let json =
            serde_json::to_string_pretty(&summary).map_err(|source| WorldError::Json { file: path.clone(), source })?;
        std::fs::write(&path, json + "\n").map_err(|source| WorldError::Write { file: path, source })
    }
}

/// Export a scene's ground truth of the change into `dir`: `reference.ply`,
/// `damaged.ply`, `changed_reference.ply`, `changed_damaged.ply`, `truth.json`.
pub fn export_truth(scene_name_or_path: &str, dir: &Path) -> Result<ChangeTruth, WorldError> {
    let truth = ChangeTruth::resolve(scene_name_or_path)?;
    truth.write(dir)?;
    Ok(truth)
}

fn changed_mesh(scene: &Scene) -> TriMesh {
    let mut mesh = TriMesh::default();
    for part in scene.parts().iter().filter(|p| p.is_changed()) {
        mesh.append(&part.mesh);
    }
    mesh.uvs = None;
    mesh
}

fn area_centroid(mesh: &TriMesh) -> Point3<f64> {
    let mut weighted = nalgebra::Vector3::zeros();
    let mut area = 0.0;
    for k in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.corners(k);
        let w = (b - a).cross(&(c - a)).norm() / 2.0;
        weighted += (a.coords + b.coords + c.coords) / 3.0 * w;
        area += w;
    }
    if area > 0.0 { Point3::from(weighted / area) } else { mesh_bounds(mesh).centre() }
}
