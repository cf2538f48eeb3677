//! Tracks: verified pairwise matches joined into multi-view observations of
//! one 3D point (union–find over `(frame, keypoint)`), and their first
//! position, triangulated from the prior poses by linear least squares.
//!
//! A track may hold one keypoint per frame: a match that would give it a
//! second (a wrong match somewhere along its chain) is left out.

use std::collections::HashMap;

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Vector3};

/// A verified frame pair `(i, j)` and its matches `(keypoint in i, keypoint in j)`.
pub type PairMatches = ((usize, usize), Vec<(usize, usize)>);

/// One observation: a keypoint of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Index of the frame.
    pub frame: usize,
    /// Normalised image coordinates (x/z, y/z) of the keypoint.
    pub ray: Point2<f64>,
    /// The keypoint's pixel, for the report and colours.
    pub pixel: Point2<f64>,
}

/// A 3D point seen in several frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Where it is seen (each frame once).
    pub observations: Vec<Observation>,
    /// Its position in the world.
    pub position: Point3<f64>,
}

/// Joins matches into tracks. `matches` holds, per verified pair `(i, j)`,
/// the keypoint index pairs; `keypoint(frame, index)` gives an
/// observation's coordinates. Tracks seen in fewer than two frames are
/// left out.
///
/// A match that would join two tracks seen in a common frame is skipped
/// (the two keypoints of that frame cannot both be the point), and pairs
/// with more matches are joined first, so the link left out is the one
/// the weaker pair made. Dropping such a track whole instead loses more
/// the more pairs are matched: one wrong link anywhere along a long chain
/// costs every observation of it.
pub fn build(
    matches: &[PairMatches],
    keypoint: impl Fn(usize, usize) -> (Point2<f64>, Point2<f64>),
) -> Vec<Vec<Observation>> {
    let mut id_of: HashMap<(usize, usize), usize> = HashMap::new();
    let mut parent: Vec<usize> = Vec::new();
    // Per root, its (frame, keypoint) members.
    let mut members: Vec<Vec<(usize, usize)>> = Vec::new();
    let mut node = |key: (usize, usize), parent: &mut Vec<usize>, members: &mut Vec<Vec<(usize, usize)>>| {
        *id_of.entry(key).or_insert_with(|| {
            parent.push(parent.len());
            members.push(vec![key]);
            parent.len() - 1
        })
    };
    fn root(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut order: Vec<&PairMatches> = matches.iter().collect();
    order.sort_by_key(|(pair, m)| (std::cmp::Reverse(m.len()), *pair));
    for ((i, j), pairs) in order {
        for &(ki, kj) in pairs {
            let a = node((*i, ki), &mut parent, &mut members);
            let b = node((*j, kj), &mut parent, &mut members);
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            if ra == rb || members[ra].iter().any(|m| members[rb].iter().any(|n| n.0 == m.0)) {
                continue;
            }
            let (kept, joined) = (ra.min(rb), ra.max(rb));
            parent[joined] = kept;
            let moved = std::mem::take(&mut members[joined]);
            members[kept].extend(moved);
        }
    }
    let mut groups: Vec<Vec<(usize, usize)>> = members.into_iter().filter(|m| m.len() >= 2).collect();
    for group in &mut groups {
        group.sort_unstable();
    }
    groups.sort_unstable();
    groups
        .into_iter()
        .map(|group| {
            group
                .into_iter()
                .map(|(frame, index)| {
                    let (ray, pixel) = keypoint(frame, index);
                    Observation { frame, ray, pixel }
                })
                .collect()
        })
        .collect()
}

/// The point nearest (in least squares) to every observation's ray, given
/// each frame's `camera_from_world`. `None` when the rays are near
/// parallel (less than `min_angle_deg` between the widest pair) or the
/// point lies behind a camera.
pub fn triangulate(
    observations: &[Observation],
    camera_from_world: &[Isometry3<f64>],
    min_angle_deg: f64,
) -> Option<Point3<f64>> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    let mut directions = Vec::with_capacity(observations.len());
    for o in observations {
        let world_from_camera = camera_from_world[o.frame].inverse();
        let centre = world_from_camera.translation.vector;
        let direction = (world_from_camera.rotation * Vector3::new(o.ray.x, o.ray.y, 1.0)).normalize();
        // (I − d dᵀ) projects onto the plane normal to the ray.
        let projector = Matrix3::identity() - direction * direction.transpose();
        a += projector;
        b += projector * centre;
        directions.push(direction);
    }
    let widest = directions
        .iter()
        .enumerate()
        .flat_map(|(i, d)| directions[i + 1..].iter().map(move |e| d.dot(e)))
        .fold(1.0f64, f64::min);
    if widest > min_angle_deg.to_radians().cos() {
        return None;
    }
    let point = Point3::from(a.try_inverse()? * b);
    let in_front = observations.iter().all(|o| (camera_from_world[o.frame] * point).z > 0.0);
    in_front.then_some(point)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn chained_matches_become_one_track() {
        let matches = vec![((0, 1), vec![(5, 7), (6, 8)]), ((1, 2), vec![(7, 9), (8, 10)])];
        let tracks = build(&matches, |f, k| (Point2::new(f as f64, k as f64), Point2::origin()));
        assert_eq!(tracks.len(), 2);
        let frames: Vec<usize> = tracks[0].iter().map(|o| o.frame).collect();
        assert_eq!(frames, vec![0, 1, 2]);
        assert_eq!(tracks[0][2].ray, Point2::new(2.0, 9.0));
        assert_eq!(tracks[1][2].ray, Point2::new(2.0, 10.0));
    }

    #[test]
    fn a_weak_match_that_would_put_two_keypoints_of_a_frame_in_one_track_is_left_out_and_the_track_kept() {
        let matches = vec![
            // Closes 6–8–10 back onto frame 0's keypoint 11: two keypoints
            // of frame 0. The pair with one match is the weaker, and its
            // link goes.
            ((0, 2), vec![(11, 10)]),
            ((0, 1), vec![(5, 7), (6, 8)]),
            ((1, 2), vec![(7, 9), (8, 10)]),
        ];
        let tracks = build(&matches, |f, k| (Point2::new(f as f64, k as f64), Point2::origin()));
        let keypoints: Vec<Vec<(usize, f64)>> =
            tracks.iter().map(|t| t.iter().map(|o| (o.frame, o.ray.y)).collect()).collect();
        assert_eq!(keypoints, vec![vec![(0, 5.0), (1, 7.0), (2, 9.0)], vec![(0, 6.0), (1, 8.0), (2, 10.0)]]);
    }

    #[test]
    fn two_cameras_triangulate_the_point_both_see() {
        let point = Point3::new(0.3, -0.2, 5.0);
        let cameras: Vec<Isometry3<f64>> = [-1.0, 1.0]
            .iter()
            .map(|x| Isometry3::from_parts(Translation3::new(-x, 0.0, 0.0), UnitQuaternion::identity()))
            .collect();
        let observations: Vec<Observation> = cameras
            .iter()
            .enumerate()
            .map(|(frame, c)| {
                let p = c * point;
                Observation { frame, ray: Point2::new(p.x / p.z, p.y / p.z), pixel: Point2::origin() }
            })
            .collect();
        let found = triangulate(&observations, &cameras, 1.0).unwrap();
        assert!((found - point).norm() < 1e-9);
        // From one camera twice there is no baseline.
        let same = [observations[0], Observation { frame: 0, ..observations[0] }];
        assert!(triangulate(&same, &cameras, 1.0).is_none());
    }
}
