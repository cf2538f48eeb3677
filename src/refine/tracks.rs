//! Tracks: verified pairwise matches joined into multi-view observations of
//! one 3D point (union–find over `(frame, keypoint)`), and their first
//! position, triangulated from the prior poses by linear least squares.
//!
//! A track may hold one keypoint per frame: a match that would give it a
//! second (a wrong match somewhere along its chain) is left out. Once the
//! poses are consistent, a track is also split where its observations do
//! not meet in one point ([`triangulate_split`]): a wrong match that joined
//! two points' chains makes two tracks, not one that the adjustment then
//! cuts down to the larger part.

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

/// `observations` triangulated as one point or, where a wrong match joined
/// two points' chains, as one point per chain. When the least-squares
/// point misses an observation by more than `max_error_px` (pixels, at
/// each frame's `focal_px`), the largest group of observations that all
/// meet within that of one point is taken (a hypothesis from each pair at
/// least `min_angle_deg` apart, as COLMAP's triangulation does, refined by
/// least squares over its inliers), then the largest of the rest, while
/// groups of three or more are found. A group seen only twice is as likely
/// two wrong matches as a point (on repeated texture they meet anywhere
/// along the epipolar line), so it makes no track, and nor do the
/// observations left over. Where fewer than two groups are found the track
/// stays whole: a stray observation is the adjustment's robust loss to
/// drop, and on the DJI set cutting such tracks down here made the poses
/// worse.
pub fn triangulate_split(
    observations: &[Observation],
    camera_from_world: &[Isometry3<f64>],
    focal_px: &[f64],
    max_error_px: f64,
    min_angle_deg: f64,
) -> Vec<(Vec<Observation>, Point3<f64>)> {
    let within = |o: &Observation, point: &Point3<f64>| {
        let p = camera_from_world[o.frame] * point;
        p.z > 0.0 && (p.coords.xy() / p.z - o.ray.coords).norm() * focal_px[o.frame] <= max_error_px
    };
    let whole = triangulate(observations, camera_from_world, min_angle_deg);
    let as_one = |point: Option<Point3<f64>>| point.map(|p| vec![(observations.to_vec(), p)]).unwrap_or_default();
    // Most tracks meet in one point: no search.
    if whole.is_some_and(|point| observations.iter().all(|o| within(o, &point))) || observations.len() < 6 {
        return as_one(whole);
    }
    let mut rest = observations.to_vec();
    let mut groups = Vec::new();
    while rest.len() >= 3 {
        let Some((inliers, point)) = largest_group(&rest, camera_from_world, min_angle_deg, &within) else {
            break;
        };
        if inliers.len() < 3 {
            break;
        }
        let mut group = Vec::with_capacity(inliers.len());
        let mut others = Vec::with_capacity(rest.len() - inliers.len());
        for (k, o) in rest.into_iter().enumerate() {
            if inliers.contains(&k) { group.push(o) } else { others.push(o) }
        }
        groups.push((group, point));
        rest = others;
    }
    if groups.len() >= 2 { groups } else { as_one(whole) }
}

/// The hypothesis with most inliers (indices into `observations`) of at
/// least two, refined once by least squares; `None` when no pair makes one.
/// Tracks longer than a dozen observations try each of eight spread anchors
/// against every other observation instead of every pair.
fn largest_group(
    observations: &[Observation],
    camera_from_world: &[Isometry3<f64>],
    min_angle_deg: f64,
    within: &impl Fn(&Observation, &Point3<f64>) -> bool,
) -> Option<(Vec<usize>, Point3<f64>)> {
    let n = observations.len();
    let anchors: Vec<usize> = if n <= 12 { (0..n).collect() } else { (0..8).map(|k| k * n / 8).collect() };
    let inliers_of =
        |point: &Point3<f64>| -> Vec<usize> { (0..n).filter(|&k| within(&observations[k], point)).collect() };
    let mut best: Option<(Vec<usize>, Point3<f64>)> = None;
    for &a in &anchors {
        for b in 0..n {
            if b == a || (b < a && anchors.contains(&b)) {
                continue;
            }
            let Some(point) = triangulate(&[observations[a], observations[b]], camera_from_world, min_angle_deg) else {
                continue;
            };
            let inliers = inliers_of(&point);
            if inliers.len() >= 2 && best.as_ref().is_none_or(|(kept, _)| inliers.len() > kept.len()) {
                best = Some((inliers, point));
            }
        }
    }
    let (inliers, point) = best?;
    let subset: Vec<Observation> = inliers.iter().map(|&k| observations[k]).collect();
    // The least-squares point over the inliers, where it keeps at least
    // as many; else the pair's.
    let refined = triangulate(&subset, camera_from_world, min_angle_deg).map(|p| (inliers_of(&p), p));
    match refined {
        Some((kept, refined)) if kept.len() >= inliers.len() => Some((kept, refined)),
        _ => Some((inliers, point)),
    }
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

    /// Eight cameras on a line at x = −3.5 … 3.5 m, looking along +z.
    fn row_of_cameras() -> Vec<Isometry3<f64>> {
        (0..8)
            .map(|k| Isometry3::from_parts(Translation3::new(3.5 - k as f64, 0.0, 0.0), UnitQuaternion::identity()))
            .collect()
    }

    fn seen(cameras: &[Isometry3<f64>], frames: std::ops::Range<usize>, point: Point3<f64>) -> Vec<Observation> {
        frames
            .map(|frame| {
                let p = cameras[frame] * point;
                Observation { frame, ray: Point2::new(p.x / p.z, p.y / p.z), pixel: Point2::origin() }
            })
            .collect()
    }

    fn frames_of(split: &[(Vec<Observation>, Point3<f64>)]) -> Vec<Vec<usize>> {
        split.iter().map(|(o, _)| o.iter().map(|o| o.frame).collect()).collect()
    }

    #[test]
    fn a_track_whose_observations_meet_in_one_point_stays_one_track() {
        let cameras = row_of_cameras();
        let point = Point3::new(0.2, 0.1, 6.0);
        let observations = seen(&cameras, 0..8, point);
        let split = triangulate_split(&observations, &cameras, &[500.0; 8], 3.0, 1.0);
        assert_eq!(split.len(), 1);
        assert_eq!(split[0].0, observations);
        assert!((split[0].1 - point).norm() < 1e-9);
    }

    #[test]
    fn a_track_that_a_wrong_match_chained_across_two_points_splits_into_one_track_per_point() {
        let cameras = row_of_cameras();
        // Frames 0–4 see one corner, frames 5–7 another 40 cm away: a
        // wrong match between frames 4 and 5 joined their chains.
        let (first, second) = (Point3::new(0.2, 0.1, 6.0), Point3::new(0.6, 0.1, 6.0));
        let observations: Vec<Observation> =
            seen(&cameras, 0..5, first).into_iter().chain(seen(&cameras, 5..8, second)).collect();
        let split = triangulate_split(&observations, &cameras, &[500.0; 8], 3.0, 1.0);
        assert_eq!(frames_of(&split), vec![vec![0, 1, 2, 3, 4], vec![5, 6, 7]]);
        assert!((split[0].1 - first).norm() < 1e-9);
        assert!((split[1].1 - second).norm() < 1e-9);
    }

    #[test]
    fn a_part_of_a_split_track_seen_only_twice_makes_no_track() {
        let cameras = row_of_cameras();
        let points = [Point3::new(0.2, 0.1, 6.0), Point3::new(0.6, 0.1, 6.0), Point3::new(-0.5, 0.3, 6.0)];
        let observations: Vec<Observation> = seen(&cameras, 0..3, points[0])
            .into_iter()
            .chain(seen(&cameras, 3..6, points[1]))
            .chain(seen(&cameras, 6..8, points[2]))
            .collect();
        let split = triangulate_split(&observations, &cameras, &[500.0; 8], 3.0, 1.0);
        assert_eq!(frames_of(&split), vec![vec![0, 1, 2], vec![3, 4, 5]]);
    }

    #[test]
    fn a_track_with_one_stray_observation_stays_whole_for_the_adjustment_to_drop_it() {
        let cameras = row_of_cameras();
        let mut observations = seen(&cameras, 0..8, Point3::new(0.2, 0.1, 6.0));
        observations[7].ray.y += 0.05; // 25 px off at 500 px focal.
        let split = triangulate_split(&observations, &cameras, &[500.0; 8], 3.0, 1.0);
        assert_eq!(split.len(), 1);
        assert_eq!(split[0].0, observations);
    }
}
