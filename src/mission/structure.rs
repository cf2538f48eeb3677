//! The structure as a solid: a rounded convex polygon (the footprint)
//! extruded from the ground to its height.
//!
//! One representation covers every planned shape: a cylinder is a single
//! vertex grown by its radius, a box is a rectangle grown by nothing, and the
//! path at a distance `d` from either is the same footprint grown by `d`.
//! That growth is the Minkowski sum with a disk, so offsets are *rounded*
//! (constant distance at corners), never mitered, and the distance from any
//! point to the solid is exact and convex — which lets the safety check find
//! the closest approach of a whole segment, not just its end points.
//!
//! The boundary of a footprint is a loop of pieces (an arc about each
//! vertex, then the edge to the next vertex). A place on the loop is a
//! [`LoopPosition`]: piece index plus fraction, which is the same physical
//! place (same nearest surface point, same normal) at every growth — so rings
//! at different distances can be chained without crossing the structure.

use std::f64::consts::TAU;

use nalgebra::{Vector2, Vector3};
use serde::Serialize;

use crate::mission::spec::{MissionSpec, ShapeSpec};

/// A rounded convex polygon: the points within `radius_m` of the convex
/// polygon `core` (counter-clockwise, seen from above; one vertex for a disk).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Footprint {
    /// Convex polygon vertices (east, north), counter-clockwise.
    pub core_en_m: Vec<[f64; 2]>,
    /// Rounding radius, metres.
    pub radius_m: f64,
}

/// One piece of a footprint's boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Piece {
    /// An arc about a core vertex, sweeping counter-clockwise.
    Arc {
        /// The vertex.
        center: Vector2<f64>,
        /// Direction of the outward normal where the arc starts, radians from east.
        start_rad: f64,
        /// Sweep, radians (the polygon's exterior angle at this vertex).
        sweep_rad: f64,
    },
    /// A core edge, pushed out by the radius.
    Edge {
        /// Start vertex.
        from: Vector2<f64>,
        /// End vertex.
        to: Vector2<f64>,
        /// Outward unit normal.
        normal: Vector2<f64>,
    },
}

/// A place on a footprint's boundary: `piece + fraction`, in `[0, pieces)`.
pub type LoopPosition = f64;

impl Footprint {
    /// The footprint of a spec's structure (without clearance).
    pub fn of(shape: &ShapeSpec) -> Self {
        match *shape {
            ShapeSpec::Cylinder { radius_m } => Footprint { core_en_m: vec![[0.0, 0.0]], radius_m },
            ShapeSpec::Box { length_m, width_m, yaw_deg } => {
                // Length along the heading (clockwise from north), width across it.
                let yaw = yaw_deg.to_radians();
                let along = Vector2::new(yaw.sin(), yaw.cos());
                let across = Vector2::new(yaw.cos(), -yaw.sin());
                let (hl, hw) = (length_m / 2.0, width_m / 2.0);
                let mut corners: Vec<Vector2<f64>> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                    .iter()
                    .map(|&(a, c)| along * (a * hl) + across * (c * hw))
                    .collect();
                if signed_area(&corners) < 0.0 {
                    corners.reverse();
                }
                Footprint { core_en_m: corners.iter().map(|v| [v.x, v.y]).collect(), radius_m: 0.0 }
            }
        }
    }

    /// The same footprint grown outward by `by_m`.
    pub fn grown(&self, by_m: f64) -> Self {
        Footprint { core_en_m: self.core_en_m.clone(), radius_m: self.radius_m + by_m }
    }

    fn core(&self) -> Vec<Vector2<f64>> {
        self.core_en_m.iter().map(|p| Vector2::new(p[0], p[1])).collect()
    }

    /// Signed horizontal distance from `point` to the footprint's boundary:
    /// positive outside, negative inside.
    pub fn signed_distance_m(&self, point: &Vector2<f64>) -> f64 {
        let core = self.core();
        let n = core.len();
        let to_core = if n == 1 {
            (point - core[0]).norm()
        } else {
            let mut inside = n >= 3;
            let mut nearest = f64::INFINITY;
            for i in 0..n {
                let (a, b) = (core[i], core[(i + 1) % n]);
                nearest = nearest.min(segment_distance(point, &a, &b));
                let edge = b - a;
                if edge.x * (point.y - a.y) - edge.y * (point.x - a.x) < 0.0 {
                    inside = false;
                }
            }
            if inside { -nearest } else { nearest }
        };
        to_core - self.radius_m
    }

    /// The boundary's pieces, in counter-clockwise order, starting with the
    /// arc about the first vertex.
    pub fn pieces(&self) -> Vec<Piece> {
        let core = self.core();
        let n = core.len();
        if n == 1 {
            return vec![Piece::Arc { center: core[0], start_rad: -TAU / 4.0, sweep_rad: TAU }];
        }
        let normal_of = |i: usize| {
            let edge = (core[(i + 1) % n] - core[i]).normalize();
            Vector2::new(edge.y, -edge.x)
        };
        let mut pieces = Vec::with_capacity(2 * n);
        for i in 0..n {
            let before = normal_of((i + n - 1) % n);
            let after = normal_of(i);
            let start_rad = before.y.atan2(before.x);
            let sweep_rad = (after.y.atan2(after.x) - start_rad).rem_euclid(TAU);
            pieces.push(Piece::Arc { center: core[i], start_rad, sweep_rad });
            pieces.push(Piece::Edge { from: core[i], to: core[(i + 1) % n], normal: after });
        }
        pieces
    }

    /// Point on the boundary at `position` and the outward normal there.
    pub fn point_at(&self, pieces: &[Piece], position: LoopPosition) -> (Vector2<f64>, Vector2<f64>) {
        let count = pieces.len();
        let position = position.rem_euclid(count as f64);
        let index = (position.floor() as usize).min(count - 1);
        let fraction = position - index as f64;
        match pieces[index] {
            Piece::Arc { center, start_rad, sweep_rad } => {
                let angle = start_rad + fraction * sweep_rad;
                let normal = Vector2::new(angle.cos(), angle.sin());
                (center + normal * self.radius_m, normal)
            }
            Piece::Edge { from, to, normal } => (from + (to - from) * fraction + normal * self.radius_m, normal),
        }
    }

    /// Length of a piece of this footprint's boundary, metres.
    pub fn piece_length_m(&self, piece: &Piece) -> f64 {
        match *piece {
            Piece::Arc { sweep_rad, .. } => sweep_rad * self.radius_m,
            Piece::Edge { from, to, .. } => (to - from).norm(),
        }
    }

    /// Length of the whole boundary, metres.
    pub fn perimeter_m(&self) -> f64 {
        self.pieces().iter().map(|p| self.piece_length_m(p)).sum()
    }

    /// The loop position whose outward normal is closest to `direction`.
    pub fn position_facing(&self, pieces: &[Piece], direction: &Vector2<f64>) -> LoopPosition {
        let steps = 720 * pieces.len();
        (0..steps)
            .map(|k| k as f64 / steps as f64 * pieces.len() as f64)
            .max_by(|a, b| {
                let da = self.point_at(pieces, *a).1.dot(direction);
                let db = self.point_at(pieces, *b).1.dot(direction);
                da.total_cmp(&db)
            })
            .unwrap_or(0.0)
    }

    /// Axis-aligned bounds `[min_e, min_n, max_e, max_n]`, metres.
    pub fn bounds_m(&self) -> [f64; 4] {
        let r = self.radius_m;
        self.core_en_m.iter().fold([f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY], |b, p| {
            [b[0].min(p[0] - r), b[1].min(p[1] - r), b[2].max(p[0] + r), b[3].max(p[1] + r)]
        })
    }

    /// A closed outline of the boundary as points, `segments_per_turn` per
    /// full turn of arc (for drawings and map exports).
    pub fn outline_m(&self, segments_per_turn: usize) -> Vec<Vector2<f64>> {
        let pieces = self.pieces();
        let mut points = Vec::new();
        for (i, piece) in pieces.iter().enumerate() {
            let steps = match piece {
                Piece::Arc { sweep_rad, .. } if self.radius_m > 0.0 => {
                    ((sweep_rad / TAU) * segments_per_turn as f64).ceil().max(1.0) as usize
                }
                _ => 1,
            };
            for s in 0..steps {
                points.push(self.point_at(&pieces, i as f64 + s as f64 / steps as f64).0);
            }
        }
        points
    }
}

/// The structure's solid: a footprint extruded from the ground (z = 0) to `height_m`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Solid {
    /// Horizontal footprint.
    pub footprint: Footprint,
    /// Height of the top face above the ground, metres.
    pub height_m: f64,
}

/// A surface point used by the coverage analysis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceSample {
    /// Position, local ENU metres.
    pub position_m: Vector3<f64>,
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// Where it is, for the unrolled coverage map.
    pub face: Face,
    /// Horizontal coordinate on its face: loop position on the side, east on the roof.
    pub u: f64,
    /// Vertical coordinate: height on the side, north on the roof.
    pub v: f64,
}

/// Which face of the solid a sample lies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Face {
    /// The vertical walls.
    Side,
    /// The top face.
    Roof,
}

impl Solid {
    /// The nominal solid of a spec (no clearance).
    pub fn of(spec: &MissionSpec) -> Self {
        Solid { footprint: Footprint::of(&spec.shape), height_m: spec.height_m }
    }

    /// The solid grown by `by_m` in every direction above ground.
    pub fn grown(&self, by_m: f64) -> Self {
        Solid { footprint: self.footprint.grown(by_m), height_m: self.height_m + by_m }
    }

    /// Euclidean distance from `point` to the solid (0 inside).
    pub fn distance_m(&self, point: &Vector3<f64>) -> f64 {
        let horizontal = self.footprint.signed_distance_m(&point.xy()).max(0.0);
        let vertical = (point.z - self.height_m).max(0.0);
        horizontal.hypot(vertical)
    }

    /// Closest approach of the segment `a`–`b` to the solid, and where.
    /// The distance to a convex solid is a convex function along a line, so a
    /// golden-section search finds the true minimum (to 1e-9 of the length).
    pub fn segment_clearance_m(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let at = |t: f64| a + (b - a) * t;
        let f = |t: f64| self.distance_m(&at(t));
        let ratio = (5f64.sqrt() - 1.0) / 2.0;
        let (mut lo, mut hi) = (0.0, 1.0);
        let mut x1 = hi - ratio * (hi - lo);
        let mut x2 = lo + ratio * (hi - lo);
        let (mut f1, mut f2) = (f(x1), f(x2));
        for _ in 0..48 {
            if f1 <= f2 {
                hi = x2;
                x2 = x1;
                f2 = f1;
                x1 = hi - ratio * (hi - lo);
                f1 = f(x1);
            } else {
                lo = x1;
                x1 = x2;
                f1 = f2;
                x2 = lo + ratio * (hi - lo);
                f2 = f(x2);
            }
        }
        [0.0, 1.0, (lo + hi) / 2.0]
            .into_iter()
            .map(|t| (f(t), at(t)))
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .unwrap_or((f(0.0), *a))
    }

    /// Area of the walls plus the roof, square metres.
    pub fn surface_area_m2(&self) -> f64 {
        self.footprint.perimeter_m() * self.height_m + self.roof_area_m2()
    }

    /// Area of the roof, square metres.
    pub fn roof_area_m2(&self) -> f64 {
        let core = self.footprint.core();
        let r = self.footprint.radius_m;
        let core_perimeter: f64 = (0..core.len()).map(|i| (core[(i + 1) % core.len()] - core[i]).norm()).sum::<f64>()
            * if core.len() == 2 { 0.5 } else { 1.0 };
        signed_area(&core).abs() + core_perimeter * r + std::f64::consts::PI * r * r
    }

    /// Samples on an even grid over the walls and the roof (the ground face
    /// is never seen), about `target_count` of them, each standing for the
    /// same area.
    pub fn surface_samples(&self, target_count: usize) -> Vec<SurfaceSample> {
        let spacing_m = (self.surface_area_m2() / target_count.max(1) as f64).sqrt().max(1e-3);
        let mut samples = Vec::with_capacity(target_count + target_count / 4);
        let pieces = self.footprint.pieces();
        let rows = (self.height_m / spacing_m).ceil().max(1.0) as usize;
        let dz = self.height_m / rows as f64;
        for (index, piece) in pieces.iter().enumerate() {
            let length = self.footprint.piece_length_m(piece);
            if length <= 1e-9 {
                continue;
            }
            let columns = (length / spacing_m).round().max(1.0) as usize;
            for c in 0..columns {
                let position = index as f64 + (c as f64 + 0.5) / columns as f64;
                let (xy, normal) = self.footprint.point_at(&pieces, position);
                for r in 0..rows {
                    let z = (r as f64 + 0.5) * dz;
                    samples.push(SurfaceSample {
                        position_m: Vector3::new(xy.x, xy.y, z),
                        normal: Vector3::new(normal.x, normal.y, 0.0),
                        face: Face::Side,
                        u: position,
                        v: z,
                    });
                }
            }
        }
        let [min_e, min_n, max_e, max_n] = self.footprint.bounds_m();
        let mut n = min_n + spacing_m / 2.0;
        while n < max_n {
            let mut e = min_e + spacing_m / 2.0;
            while e < max_e {
                if self.footprint.signed_distance_m(&Vector2::new(e, n)) < 0.0 {
                    samples.push(SurfaceSample {
                        position_m: Vector3::new(e, n, self.height_m),
                        normal: Vector3::z(),
                        face: Face::Roof,
                        u: e,
                        v: n,
                    });
                }
                e += spacing_m;
            }
            n += spacing_m;
        }
        samples
    }
}

fn segment_distance(p: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    let ab = b - a;
    let t = if ab.norm_squared() > 0.0 { ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * t)).norm()
}

fn signed_area(polygon: &[Vector2<f64>]) -> f64 {
    let n = polygon.len();
    (0..n)
        .map(|i| {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum::<f64>()
        / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cylinder(radius_m: f64) -> Footprint {
        Footprint::of(&ShapeSpec::Cylinder { radius_m })
    }

    fn building() -> Footprint {
        Footprint::of(&ShapeSpec::Box { length_m: 40.0, width_m: 20.0, yaw_deg: 30.0 })
    }

    #[test]
    fn distance_to_a_cylinder_footprint_is_radial() {
        let f = cylinder(4.0);
        assert!((f.signed_distance_m(&Vector2::new(10.0, 0.0)) - 6.0).abs() < 1e-12);
        assert!((f.signed_distance_m(&Vector2::new(0.0, 1.0)) + 3.0).abs() < 1e-12);
    }

    #[test]
    fn every_point_of_a_grown_box_is_at_the_growth_distance() {
        let f = building();
        let grown = f.grown(15.0);
        let pieces = grown.pieces();
        for k in 0..400 {
            let position = k as f64 / 400.0 * pieces.len() as f64;
            let (p, normal) = grown.point_at(&pieces, position);
            assert!((f.signed_distance_m(&p) - 15.0).abs() < 1e-9, "at {position}");
            // The normal points away from the structure.
            assert!(f.signed_distance_m(&(p + normal)) > 15.0 + 0.99);
        }
        // Rounded, not mitered: perimeter = box perimeter + 2π·15.
        assert!((grown.perimeter_m() - (120.0 + TAU * 15.0)).abs() < 1e-9);
    }

    #[test]
    fn box_corners_are_counter_clockwise_and_rotated_by_the_heading() {
        let f = Footprint::of(&ShapeSpec::Box { length_m: 10.0, width_m: 2.0, yaw_deg: 90.0 });
        let core = f.core();
        assert!(signed_area(&core) > 0.0);
        // Heading 90° puts the length along east.
        let [min_e, min_n, max_e, max_n] = f.bounds_m();
        assert!((max_e - min_e - 10.0).abs() < 1e-9 && (max_n - min_n - 2.0).abs() < 1e-9);
    }

    #[test]
    fn segment_clearance_finds_the_closest_point_between_end_points() {
        let solid = Solid { footprint: cylinder(4.0), height_m: 30.0 };
        // A chord past the cylinder at 10 m from its axis, both ends far away.
        let (clearance, at) =
            solid.segment_clearance_m(&Vector3::new(-50.0, 10.0, 5.0), &Vector3::new(50.0, 10.0, 5.0));
        assert!((clearance - 6.0).abs() < 1e-6, "{clearance}");
        assert!(at.x.abs() < 1e-3);
        // Over the top: 5 m above the roof.
        let (clearance, _) = solid.segment_clearance_m(&Vector3::new(-50.0, 0.0, 35.0), &Vector3::new(50.0, 0.0, 35.0));
        assert!((clearance - 5.0).abs() < 1e-6);
        // Through the structure.
        let (clearance, _) = solid.segment_clearance_m(&Vector3::new(-50.0, 0.0, 5.0), &Vector3::new(50.0, 0.0, 5.0));
        assert!(clearance < 1e-6, "{clearance}");
    }

    #[test]
    fn surface_samples_cover_walls_and_roof_evenly() {
        let solid = Solid { footprint: cylinder(4.0), height_m: 30.0 };
        let samples = solid.surface_samples(10_000);
        let roof = samples.iter().filter(|s| s.face == Face::Roof).count() as f64;
        let expected_roof_share = solid.roof_area_m2() / solid.surface_area_m2();
        assert!((roof / samples.len() as f64 - expected_roof_share).abs() < 0.01);
        assert!((samples.len() as f64 - 10_000.0).abs() < 1_000.0, "{}", samples.len());
        for s in &samples {
            assert!((s.normal.norm() - 1.0).abs() < 1e-9);
            assert!(solid.distance_m(&(s.position_m + s.normal * 0.5)) > 0.49);
        }
    }

    #[test]
    fn roof_area_of_a_rounded_box_adds_the_rim_and_the_corner_disk() {
        let solid = Solid { footprint: building().grown(1.0), height_m: 1.0 };
        assert!((solid.roof_area_m2() - (800.0 + 120.0 + std::f64::consts::PI)).abs() < 1e-9);
    }
}
