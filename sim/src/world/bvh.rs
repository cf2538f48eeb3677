//! A bounding-volume hierarchy over triangles: closest-hit and any-hit ray
//! queries and nearest-point distance queries.
//!
//! Built top-down with the binned surface-area heuristic (Wald, "On fast
//! construction of SAH-based bounding volume hierarchies", 2007): at every
//! node the centroids are dropped into 12 bins per axis and the split plane
//! minimising `SA(L)·N(L) + SA(R)·N(R)` wins; nodes whose best split is no
//! cheaper than a leaf become leaves (up to 8 triangles), larger ones fall
//! back to a median split so the depth stays logarithmic. Nodes are stored
//! depth-first in one array (the left child follows its parent), which keeps
//! traversal a loop over a small fixed stack.
//!
//! Ray–triangle intersection is Möller–Trumbore ("Fast, minimum storage
//! ray/triangle intersection", 1997); point–triangle distance is the
//! Voronoi-region method of Ericson, *Real-Time Collision Detection*, §5.1.5.
//! Everything is f64: scenes are a few metres to a few hundred metres across
//! and grazing hits on thin members must not leak.
//!
//! This module owns no scene semantics (parts, materials); it knows triangle
//! indices only.

use nalgebra::{Point3, Vector3};

/// An axis-aligned bounding box, metres in the frame of the triangles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Point3<f64>,
    /// Largest corner.
    pub max: Point3<f64>,
}

impl Aabb {
    /// The empty box (grows from nothing).
    pub fn empty() -> Self {
        Aabb { min: Point3::from([f64::INFINITY; 3]), max: Point3::from([f64::NEG_INFINITY; 3]) }
    }

    /// Whether nothing has been added.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// Grow to contain a point.
    pub fn grow(&mut self, p: &Point3<f64>) {
        self.min = self.min.inf(p);
        self.max = self.max.sup(p);
    }

    /// The smallest box containing both.
    pub fn union(&self, other: &Aabb) -> Aabb {
        Aabb { min: self.min.inf(&other.min), max: self.max.sup(&other.max) }
    }

    /// Centre of the box.
    pub fn centre(&self) -> Point3<f64> {
        nalgebra::center(&self.min, &self.max)
    }

    /// Edge lengths, metres.
    pub fn extent_m(&self) -> Vector3<f64> {
        self.max - self.min
    }

    fn surface_area_m2(&self) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        let e = self.extent_m();
        2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
    }

    /// Entry distance of a ray into the box (slab test), if it enters before `t_max`.
    fn ray_entry(&self, origin: &Point3<f64>, inv_dir: &Vector3<f64>, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0_f64;
        let mut t1 = t_max;
        for axis in 0..3 {
            let near = (self.min[axis] - origin[axis]) * inv_dir[axis];
            let far = (self.max[axis] - origin[axis]) * inv_dir[axis];
            // NaN (0 · ∞ on a slab face) compares false and leaves the bound as is.
            let (near, far) = if near <= far { (near, far) } else { (far, near) };
            if near > t0 {
                t0 = near;
            }
            if far < t1 {
                t1 = far;
            }
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }

    fn distance_sq_m2(&self, p: &Point3<f64>) -> f64 {
        let mut d2 = 0.0;
        for axis in 0..3 {
            let v = p[axis];
            let d = if v < self.min[axis] {
                self.min[axis] - v
            } else if v > self.max[axis] {
                v - self.max[axis]
            } else {
                0.0
            };
            d2 += d * d;
        }
        d2
    }
}

/// A triangle's vertices.
pub type Triangle = [Point3<f64>; 3];

/// Where a ray hit a triangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangleHit {
    /// Ray parameter (metres along a unit direction).
    pub t: f64,
    /// Index of the triangle in the slice the BVH was built from.
    pub triangle: usize,
    /// Barycentric weight of vertex 1.
    pub u: f64,
    /// Barycentric weight of vertex 2.
    pub v: f64,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: first index into `order`. Inner: index of the right child (the left is the next node).
    first_or_right: u32,
    /// Leaf: triangle count (> 0). Inner: 0.
    count: u32,
}

/// Precomputed edges for Möller–Trumbore.
#[derive(Clone, Copy, Debug)]
struct Prepared {
    v0: Point3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
}

/// The hierarchy. Triangle indices in answers refer to the input slice.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangle indices in leaf order.
    order: Vec<u32>,
    /// Prepared triangles in leaf order (cache-friendly traversal).
    prepared: Vec<Prepared>,
}

const BINS: usize = 12;
const MAX_LEAF: usize = 8;
const MAX_DEPTH: usize = 60;
const STACK: usize = 64;

impl Bvh {
    /// Build over the given triangles (degenerate ones are kept; they are never hit).
    pub fn build(triangles: &[Triangle]) -> Bvh {
        let mut boxes = Vec::with_capacity(triangles.len());
        let mut centroids = Vec::with_capacity(triangles.len());
        for tri in triangles {
            let mut b = Aabb::empty();
            for p in tri {
                b.grow(p);
            }
            boxes.push(b);
            centroids.push(Point3::from((tri[0].coords + tri[1].coords + tri[2].coords) / 3.0));
        }
        let mut order: Vec<u32> = (0..triangles.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * triangles.len().max(1));
        if !triangles.is_empty() {
            build_node(&mut nodes, &mut order, 0, triangles.len(), &boxes, &centroids, 0);
        }
        let prepared = order
            .iter()
            .map(|&i| {
                let [a, b, c] = triangles[i as usize];
                Prepared { v0: a, e1: b - a, e2: c - a }
            })
            .collect();
        Bvh { nodes, order, prepared }
    }

    /// Bounds of everything (empty for no triangles).
    pub fn bounds(&self) -> Aabb {
        self.nodes.first().map_or_else(Aabb::empty, |n| n.bounds)
    }

    /// The closest hit with `t_min < t < t_max` along `origin + t · direction`.
    pub fn closest_hit(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> Option<TriangleHit> {
        let mut best: Option<TriangleHit> = None;
        let mut t_best = t_max;
        self.traverse(origin, direction, t_max, |bvh, slot, t_hi| {
            if let Some((t, u, v)) = intersect(&bvh.prepared[slot], origin, direction, t_min, t_hi) {
                t_best = t;
                best = Some(TriangleHit { t, triangle: bvh.order[slot] as usize, u, v });
            }
            (false, t_best)
        });
        best
    }

    /// Whether anything is hit with `t_min < t < t_max` (shadow rays).
    pub fn any_hit(&self, origin: &Point3<f64>, direction: &Vector3<f64>, t_min: f64, t_max: f64) -> bool {
        let mut found = false;
        self.traverse(origin, direction, t_max, |bvh, slot, t_hi| {
            if intersect(&bvh.prepared[slot], origin, direction, t_min, t_hi).is_some() {
                found = true;
            }
            (found, t_max)
        });
        found
    }

    /// Front-to-back traversal up to `t_max`; `visit(bvh, slot, t_max)` returns (stop, new t_max).
    fn traverse(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        mut t_max: f64,
        mut visit: impl FnMut(&Bvh, usize, f64) -> (bool, f64),
    ) {
        let Some(root) = self.nodes.first() else { return };
        let inv_dir = direction.map(|d| 1.0 / d);
        if root.bounds.ray_entry(origin, &inv_dir, t_max).is_none() {
            return;
        }
        let mut stack = [0_u32; STACK];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if node.bounds.ray_entry(origin, &inv_dir, t_max).is_none() {
                continue;
            }
            if node.count > 0 {
                let first = node.first_or_right as usize;
                for slot in first..first + node.count as usize {
                    let (stop, t) = visit(self, slot, t_max);
                    t_max = t;
                    if stop {
                        return;
                    }
                }
                continue;
            }
            let left = stack[top] + 1;
            let right = node.first_or_right;
            let t_left = self.nodes[left as usize].bounds.ray_entry(origin, &inv_dir, t_max);
            let t_right = self.nodes[right as usize].bounds.ray_entry(origin, &inv_dir, t_max);
            // Push the far child first so the near one is popped first.
            let (first, second) = match (t_left, t_right) {
                (Some(a), Some(b)) if a <= b => (Some(right), Some(left)),
                (Some(_), Some(_)) => (Some(left), Some(right)),
                (Some(_), None) => (None, Some(left)),
                (None, Some(_)) => (None, Some(right)),
                (None, None) => (None, None),
            };
            for child in [first, second].into_iter().flatten() {
                if top < STACK {
                    stack[top] = child;
                    top += 1;
                }
            }
        }
    }

    /// Distance from `p` to the nearest triangle, if one lies within `max_distance_m`.
    pub fn nearest_distance_m(&self, p: &Point3<f64>, max_distance_m: f64) -> Option<f64> {
        self.nearest_point(p, max_distance_m).map(|(_, d)| d)
    }

    /// The point of the nearest triangle closest to `p` and its distance,
    /// if one lies within `max_distance_m`.
    pub fn nearest_point(&self, p: &Point3<f64>, max_distance_m: f64) -> Option<(Point3<f64>, f64)> {
        let root = self.nodes.first()?;
        let mut best_sq = max_distance_m * max_distance_m;
        let mut best = None;
        if root.bounds.distance_sq_m2(p) > best_sq {
            return None;
        }
        let mut stack = [0_u32; STACK];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let index = stack[top];
            let node = &self.nodes[index as usize];
            if node.bounds.distance_sq_m2(p) > best_sq {
                continue;
            }
            if node.count > 0 {
                let first = node.first_or_right as usize;
                for tri in &self.prepared[first..first + node.count as usize] {
                    let q = closest_point_on_triangle(p, &tri.v0, &(tri.v0 + tri.e1), &(tri.v0 + tri.e2));
                    let d2 = (q - p).norm_squared();
                    if d2 <= best_sq {
                        best_sq = d2;
                        best = Some(q);
                    }
                }
                continue;
            }
            let left = index + 1;
            let right = node.first_or_right;
            let d_left = self.nodes[left as usize].bounds.distance_sq_m2(p);
            let d_right = self.nodes[right as usize].bounds.distance_sq_m2(p);
            let (far, near) = if d_left <= d_right { (right, left) } else { (left, right) };
            for child in [far, near] {
                if top < STACK {
                    stack[top] = child;
                    top += 1;
                }
            }
        }
        best.map(|q| (q, best_sq.sqrt()))
    }
}

fn build_node(
    nodes: &mut Vec<Node>,
    order: &mut [u32],
    start: usize,
    end: usize,
    boxes: &[Aabb],
    centroids: &[Point3<f64>],
    depth: usize,
) -> usize {
    let index = nodes.len();
    let mut bounds = Aabb::empty();
    let mut centre_bounds = Aabb::empty();
    for &i in &order[start..end] {
        bounds = bounds.union(&boxes[i as usize]);
        centre_bounds.grow(&centroids[i as usize]);
    }
    let count = end - start;
    nodes.push(Node { bounds, first_or_right: start as u32, count: count as u32 });
    if count <= 2 || depth >= MAX_DEPTH {
        return index;
    }
    let Some(mid) = choose_split(order, start, end, boxes, centroids, &bounds, &centre_bounds) else {
        return index;
    };
    build_node(nodes, order, start, mid, boxes, centroids, depth + 1);
    let right = build_node(nodes, order, mid, end, boxes, centroids, depth + 1);
    nodes[index].first_or_right = right as u32;
    nodes[index].count = 0;
    index
}

/// Partition `order[start..end]` and return the split point, or `None` to make a leaf.
fn choose_split(
    order: &mut [u32],
    start: usize,
    end: usize,
    boxes: &[Aabb],
    centroids: &[Point3<f64>],
    bounds: &Aabb,
    centre_bounds: &Aabb,
) -> Option<usize> {
    let count = end - start;
    let extent = centre_bounds.extent_m();
    let mut best: Option<(f64, usize, usize)> = None; // (cost, axis, bins on the left)
    for axis in 0..3 {
        if extent[axis] <= 1e-12 {
            continue;
        }
        let bin_of = |c: &Point3<f64>| {
            let f = (c[axis] - centre_bounds.min[axis]) / extent[axis] * BINS as f64;
            (f as usize).min(BINS - 1)
        };
        let mut bin_box = [Aabb::empty(); BINS];
        let mut bin_count = [0_usize; BINS];
        for &i in &order[start..end] {
            let b = bin_of(&centroids[i as usize]);
            bin_box[b] = bin_box[b].union(&boxes[i as usize]);
            bin_count[b] += 1;
        }
        // Sweep from the right to get the area and count of every right side.
        let mut right_area = [0.0; BINS];
        let mut right_count = [0_usize; BINS];
        let mut acc = Aabb::empty();
        let mut n = 0;
        for b in (1..BINS).rev() {
            acc = acc.union(&bin_box[b]);
            n += bin_count[b];
            right_area[b] = acc.surface_area_m2();
            right_count[b] = n;
        }
        let mut acc = Aabb::empty();
        let mut n = 0;
        for split in 1..BINS {
            acc = acc.union(&bin_box[split - 1]);
            n += bin_count[split - 1];
            if n == 0 || right_count[split] == 0 {
                continue;
            }
            let cost = acc.surface_area_m2() * n as f64 + right_area[split] * right_count[split] as f64;
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, split));
            }
        }
    }
    let leaf_cost = bounds.surface_area_m2() * count as f64;
    match best {
        Some((cost, axis, split)) if cost < leaf_cost || count > MAX_LEAF => {
            let slice = &mut order[start..end];
            let mut left = 0;
            for k in 0..slice.len() {
                let c = centroids[slice[k] as usize][axis];
                // Same binning as above, so the partition matches the evaluated split.
                let f = (c - centre_bounds.min[axis]) / extent[axis] * BINS as f64;
                if ((f as usize).min(BINS - 1)) < split {
                    slice.swap(k, left);
                    left += 1;
                }
            }
            if left == 0 || left == slice.len() {
                median_split(order, start, end, centroids, axis)
            } else {
                Some(start + left)
            }
        }
        Some(_) => None,
        None if count > MAX_LEAF => {
            // All centroids coincide: split the list in half so leaves stay small.
            Some(start + count / 2)
        }
        None => None,
    }
}

fn median_split(order: &mut [u32], start: usize, end: usize, centroids: &[Point3<f64>], axis: usize) -> Option<usize> {
    let mid = (end - start) / 2;
    order[start..end]
        .select_nth_unstable_by(mid, |&a, &b| centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis]));
    Some(start + mid)
}

/// Möller–Trumbore: `(t, u, v)` of the hit with `t_min < t < t_max`.
fn intersect(
    tri: &Prepared,
    origin: &Point3<f64>,
    direction: &Vector3<f64>,
    t_min: f64,
    t_max: f64,
) -> Option<(f64, f64, f64)> {
    let p = direction.cross(&tri.e2);
    let det = tri.e1.dot(&p);
    if det.abs() < 1e-14 {
        return None; // parallel to the plane, or degenerate
    }
    let inv_det = 1.0 / det;
    let s = origin - tri.v0;
    let u = s.dot(&p) * inv_det;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&tri.e1);
    let v = direction.dot(&q) * inv_det;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = tri.e2.dot(&q) * inv_det;
    (t > t_min && t < t_max).then_some((t, u, v))
}

/// Ray–triangle intersection on raw vertices (the brute-force reference in tests).
pub fn intersect_triangle(
    tri: &Triangle,
    origin: &Point3<f64>,
    direction: &Vector3<f64>,
    t_min: f64,
    t_max: f64,
) -> Option<f64> {
    let prepared = Prepared { v0: tri[0], e1: tri[1] - tri[0], e2: tri[2] - tri[0] };
    intersect(&prepared, origin, direction, t_min, t_max).map(|(t, _, _)| t)
}

/// Closest point on triangle `abc` to `p` (Ericson §5.1.5).
pub fn closest_point_on_triangle(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Point3<f64> {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let denom = d1 - d3;
        return if denom.abs() > 0.0 { a + ab * (d1 / denom) } else { *a };
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let denom = d2 - d6;
        return if denom.abs() > 0.0 { a + ac * (d2 / denom) } else { *a };
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let denom = (d4 - d3) + (d5 - d6);
        return if denom.abs() > 0.0 { b + (c - b) * ((d4 - d3) / denom) } else { *b };
    }
    let sum = va + vb + vc;
    if sum.abs() <= 0.0 {
        return *a; // degenerate triangle
    }
    let v = vb / sum;
    let w = vc / sum;
    a + ab * v + ac * w
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_point(rng: &mut ChaCha8Rng, half_m: f64) -> Point3<f64> {
        Point3::new(
            rng.random_range(-half_m..half_m),
            rng.random_range(-half_m..half_m),
            rng.random_range(-half_m..half_m),
        )
    }

    fn random_triangles(rng: &mut ChaCha8Rng, count: usize) -> Vec<Triangle> {
        (0..count)
            .map(|_| {
                let c = random_point(rng, 5.0);
                let size = rng.random_range(0.05..0.8);
                [c, c + random_point(rng, size).coords, c + random_point(rng, size).coords]
            })
            .collect()
    }

    fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
        loop {
            let v = random_point(rng, 1.0).coords;
            if v.norm() > 0.1 && v.norm() <= 1.0 {
                return v.normalize();
            }
        }
    }

    #[test]
    fn closest_hits_match_brute_force_on_two_thousand_random_rays() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let triangles = random_triangles(&mut rng, 1500);
        let bvh = Bvh::build(&triangles);
        let mut hits = 0;
        for _ in 0..2000 {
            let origin = random_point(&mut rng, 8.0);
            // Half the rays aim into the cloud (mostly hits), half go anywhere (mostly misses).
            let direction = if rng.random_bool(0.5) {
                (random_point(&mut rng, 4.0) - origin).normalize()
            } else {
                random_unit(&mut rng)
            };
            let brute = triangles
                .iter()
                .enumerate()
                .filter_map(|(i, tri)| {
                    intersect_triangle(tri, &origin, &direction, 1e-9, f64::INFINITY).map(|t| (t, i))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let fast = bvh.closest_hit(&origin, &direction, 1e-9, f64::INFINITY);
            match (brute, fast) {
                (None, None) => {}
                (Some((t, _)), Some(hit)) => {
                    hits += 1;
                    assert!((t - hit.t).abs() < 1e-9, "distance differs: brute {t} m, bvh {} m", hit.t);
                    assert!(bvh.any_hit(&origin, &direction, 1e-9, f64::INFINITY));
                    assert!(!bvh.any_hit(&origin, &direction, 1e-9, t - 1e-6), "any-hit found something nearer");
                }
                (b, f) => panic!("brute force {b:?} but bvh {f:?}"),
            }
        }
        assert!(hits > 300, "the test rays should hit often enough to mean something ({hits})");
    }

    #[test]
    fn nearest_distances_and_points_match_brute_force_within_a_micrometre() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let triangles = random_triangles(&mut rng, 800);
        let bvh = Bvh::build(&triangles);
        for _ in 0..500 {
            let p = random_point(&mut rng, 7.0);
            let (brute, brute_point) = triangles
                .iter()
                .map(|t| {
                    let q = closest_point_on_triangle(&p, &t[0], &t[1], &t[2]);
                    ((q - p).norm(), q)
                })
                .fold((f64::INFINITY, p), |best, c| if c.0 < best.0 { c } else { best });
            let fast = bvh.nearest_distance_m(&p, 100.0).unwrap();
            assert!((brute - fast).abs() < 1e-6, "brute {brute} m, bvh {fast} m");
            assert_eq!(bvh.nearest_distance_m(&p, brute * 0.999), None);
            let (point, distance_m) = bvh.nearest_point(&p, 100.0).unwrap();
            assert!((distance_m - fast).abs() < 1e-12 && ((point - p).norm() - distance_m).abs() < 1e-9);
            assert!((point - brute_point).norm() < 1e-6, "bvh {point}, brute {brute_point}");
        }
    }

    #[test]
    fn closest_point_lies_on_the_triangle_and_is_nearer_than_random_points_on_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for tri in random_triangles(&mut rng, 200) {
            let p = random_point(&mut rng, 6.0);
            let q = closest_point_on_triangle(&p, &tri[0], &tri[1], &tri[2]);
            let d = (q - p).norm();
            for _ in 0..20 {
                let (mut a, mut b) = (rng.random_range(0.0..1.0), rng.random_range(0.0..1.0));
                if a + b > 1.0 {
                    (a, b) = (1.0 - a, 1.0 - b);
                }
                let s = tri[0] + (tri[1] - tri[0]) * a + (tri[2] - tri[0]) * b;
                assert!((s - p).norm() >= d - 1e-9);
            }
        }
    }

    #[test]
    fn many_coincident_triangles_still_build_and_hit() {
        let tri = [Point3::new(-1.0, -1.0, 0.0), Point3::new(1.0, -1.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        let bvh = Bvh::build(&vec![tri; 100]);
        let hit = bvh.closest_hit(&Point3::new(0.0, 0.0, 5.0), &-Vector3::z(), 0.0, f64::INFINITY).unwrap();
        assert!((hit.t - 5.0).abs() < 1e-12);
        assert!(Bvh::build(&[]).closest_hit(&Point3::origin(), &Vector3::z(), 0.0, 1.0).is_none());
    }
}
