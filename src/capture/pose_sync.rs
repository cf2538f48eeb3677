//! The camera pose at exposure time, from high-rate telemetry.
//!
//! The autopilot stamps GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, gimbal
//! attitude and CAMERA_IMAGE_CAPTURED with its own `time_boot_ms`, so the
//! samples are interpolated on the vehicle's clock: arrival jitter on the
//! link does not enter the pose at all. (A camera the companion owns stamps
//! files on the companion's clock; the link's time sync maps that onto the
//! vehicle's before it reaches this module.)
//!
//! Position is a local quadratic fit in local ENU over the samples within
//! [`SMOOTHING_HALF_WINDOW_MS`] either side of the instant, evaluated at
//! the instant: an estimator's output carries white noise of a centimetre
//! or so (and GLOBAL_POSITION_INT quantises latitude to 1.1 cm), and a
//! symmetric fit over ~25 samples at 50 Hz averages it to a third while
//! following any constant acceleration exactly. The window shrinks to stay
//! symmetric near the newest sample or a gap, and with too few samples the
//! position is interpolated linearly between its two neighbours. Attitude
//! is slerped between its neighbours (its noise is far below what matters).
//! The camera hangs on a stabilised gimbal, as in PX4's gimbal manager: its
//! heading is the vehicle's plus the gimbal's yaw relative to the vehicle,
//! its pitch is the gimbal's (absolute) and it has no roll; the mount offset
//! is a body-frame (FRD) vector turned by the full vehicle attitude.
//!
//! Pure: no clock, no I/O.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::geo::{Geodetic, LocalFrame, world_from_camera_rotation};

/// How much history is kept, vehicle milliseconds: a report re-requested
/// through a lossy link can arrive a minute after its exposure.
pub const HISTORY_MS: f64 = 120_000.0;

/// Half the span of the position fit, vehicle milliseconds. Inspection
/// shots are taken in steady flight, which a quadratic follows exactly (and
/// a symmetric fit cancels any cubic term); a step in acceleration within
/// ±0.25 s (a waypoint's braking) bends it, by an amount not measured here.
pub const SMOOTHING_HALF_WINDOW_MS: f64 = 250.0;

/// Fewer samples than this in the (symmetric) window: no fit, the two
/// neighbours are interpolated instead.
const MIN_FIT_SAMPLES: usize = 7;

/// Why no pose could be given for an instant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SyncError {
    /// The instant is before the oldest sample kept or after the newest.
    #[error("no {stream} telemetry around vehicle time {time_boot_ms:.0} ms (have {first_ms:.0}..{last_ms:.0} ms)")]
    OutOfRange {
        /// Which stream.
        stream: &'static str,
        /// The instant asked for.
        time_boot_ms: f64,
        /// Oldest sample kept.
        first_ms: f64,
        /// Newest sample kept.
        last_ms: f64,
    },
    /// The samples around the instant are too far apart to interpolate.
    #[error(
        "{stream} telemetry has a {gap_ms:.0} ms gap at vehicle time {time_boot_ms:.0} ms (at most {max_gap_ms:.0} ms)"
    )]
    Gap {
        /// Which stream.
        stream: &'static str,
        /// The instant asked for.
        time_boot_ms: f64,
        /// The gap between the samples around it.
        gap_ms: f64,
        /// The largest gap interpolated across.
        max_gap_ms: f64,
    },
}

/// The vehicle (body FRD) pose at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehiclePose {
    /// Body origin, local ENU metres.
    pub position_enu_m: Vector3<f64>,
    /// Body FRD → NED.
    pub ned_from_body: UnitQuaternion<f64>,
}

/// Gimbal angles: pitch absolute (negative down), yaw relative to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GimbalAngles {
    /// Pitch, degrees (negative down).
    pub pitch_deg: f64,
    /// Yaw relative to the vehicle's heading, degrees.
    pub yaw_deg: f64,
}

/// A camera pose in local ENU, OpenCV camera axes (x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Camera → local ENU.
    pub enu_from_camera: Isometry3<f64>,
    /// The camera centre, geodetic.
    pub geodetic: Geodetic,
    /// The gimbal angles used.
    pub gimbal: GimbalAngles,
}

impl CameraPose {
    /// The optical axis, ENU unit vector.
    pub fn forward_enu(&self) -> Vector3<f64> {
        self.enu_from_camera.rotation * Vector3::z()
    }
}

/// One timed sample.
#[derive(Debug, Clone, Copy)]
struct Sample<T> {
    time_ms: f64,
    value: T,
}

/// A time-ordered stream of samples with a bounded history.
#[derive(Debug, Clone)]
struct Stream<T> {
    name: &'static str,
    samples: VecDeque<Sample<T>>,
}

impl<T: Copy> Stream<T> {
    fn new(name: &'static str) -> Self {
        Stream { name, samples: VecDeque::new() }
    }

    /// Adds a sample; one not newer than the last is dropped (a duplicate or a
    /// reordered datagram carries nothing the stream lacks).
    fn push(&mut self, time_ms: f64, value: T) -> bool {
        if self.samples.back().is_some_and(|s| s.time_ms >= time_ms) {
            return false;
        }
        self.samples.push_back(Sample { time_ms, value });
        while self.samples.front().is_some_and(|s| s.time_ms < time_ms - HISTORY_MS) {
            self.samples.pop_front();
        }
        true
    }

    /// The samples on either side of `time_ms` and the fraction between them.
    fn around(&self, time_ms: f64, max_gap_ms: f64) -> Result<(T, T, f64), SyncError> {
        let (Some(first), Some(last)) = (self.samples.front(), self.samples.back()) else {
            return Err(SyncError::OutOfRange {
                stream: self.name,
                time_boot_ms: time_ms,
                first_ms: 0.0,
                last_ms: 0.0,
            });
        };
        if time_ms < first.time_ms || time_ms > last.time_ms {
            return Err(SyncError::OutOfRange {
                stream: self.name,
                time_boot_ms: time_ms,
                first_ms: first.time_ms,
                last_ms: last.time_ms,
            });
        }
        let after = self.samples.partition_point(|s| s.time_ms < time_ms);
        let b = self.samples[after];
        if b.time_ms == time_ms || after == 0 {
            return Ok((b.value, b.value, 0.0));
        }
        let a = self.samples[after - 1];
        let gap_ms = b.time_ms - a.time_ms;
        if gap_ms > max_gap_ms {
            return Err(SyncError::Gap { stream: self.name, time_boot_ms: time_ms, gap_ms, max_gap_ms });
        }
        Ok((a.value, b.value, (time_ms - a.time_ms) / gap_ms))
    }

    /// The latest sample at or before `time_ms` (for slowly changing values).
    fn latest_at(&self, time_ms: f64) -> Option<T> {
        let after = self.samples.partition_point(|s| s.time_ms <= time_ms);
        after.checked_sub(1).map(|i| self.samples[i].value)
    }

    fn len(&self) -> usize {
        self.samples.len()
    }
}

impl Stream<Vector3<f64>> {
    /// The value at `time_ms` of a least-squares quadratic through the
    /// samples within a window symmetric about it, at most `half_window_ms`
    /// wide on each side and never reaching past the history or across a
    /// gap longer than `max_gap_ms`; the neighbours' interpolation when the
    /// window holds fewer than [`MIN_FIT_SAMPLES`].
    fn smoothed(&self, time_ms: f64, half_window_ms: f64, max_gap_ms: f64) -> Result<Vector3<f64>, SyncError> {
        let (a, b, fraction) = self.around(time_ms, max_gap_ms)?;
        let interpolated = a.lerp(&b, fraction);
        let after = self.samples.partition_point(|s| s.time_ms < time_ms);
        // How far the samples run unbroken on each side of the instant.
        let mut before_reach_ms = 0.0;
        let mut i = after;
        while i > 0 && time_ms - self.samples[i - 1].time_ms <= half_window_ms {
            if i < self.samples.len() && self.samples[i].time_ms - self.samples[i - 1].time_ms > max_gap_ms {
                break;
            }
            i -= 1;
            before_reach_ms = time_ms - self.samples[i].time_ms;
        }
        let mut after_reach_ms = 0.0;
        let mut j = after;
        while j < self.samples.len() && self.samples[j].time_ms - time_ms <= half_window_ms {
            if j > 0 && self.samples[j].time_ms - self.samples[j - 1].time_ms > max_gap_ms {
                break;
            }
            after_reach_ms = self.samples[j].time_ms - time_ms;
            j += 1;
        }
        let half_ms = f64::min(before_reach_ms, after_reach_ms);
        let window: Vec<&Sample<Vector3<f64>>> =
            self.samples.range(i..j).filter(|s| (s.time_ms - time_ms).abs() <= half_ms).collect();
        if window.len() < MIN_FIT_SAMPLES || half_ms <= 0.0 {
            return Ok(interpolated);
        }
        // Normal equations of value = c0 + c1·τ + c2·τ², τ in half-widths;
        // the value at the instant is c0.
        let mut normal = nalgebra::Matrix3::<f64>::zeros();
        let mut rhs = nalgebra::Matrix3::<f64>::zeros();
        for s in &window {
            let tau = (s.time_ms - time_ms) / half_ms;
            let basis = Vector3::new(1.0, tau, tau * tau);
            normal += basis * basis.transpose();
            rhs += basis * s.value.transpose();
        }
        match normal.cholesky() {
            Some(cholesky) => Ok(cholesky.solve(&rhs).row(0).transpose()),
            None => Ok(interpolated),
        }
    }
}

/// The camera's mounting on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    /// Camera centre in the body frame (forward, right, down), metres.
    pub offset_frd_m: Vector3<f64>,
}

/// Telemetry history and the pose at any recent instant.
#[derive(Debug, Clone)]
pub struct PoseBuffer {
    frame: LocalFrame,
    mount: Mount,
    /// Largest gap interpolated across, milliseconds.
    max_gap_ms: f64,
    positions: Stream<Vector3<f64>>,
    attitudes: Stream<UnitQuaternion<f64>>,
    gimbals: Stream<GimbalAngles>,
}

impl PoseBuffer {
    /// An empty buffer for poses in the ENU frame `frame`. Gaps longer than
    /// `max_gap_ms` (a lost burst of telemetry) are not interpolated across.
    pub fn new(frame: LocalFrame, mount: Mount, max_gap_ms: f64) -> Self {
        PoseBuffer {
            frame,
            mount,
            max_gap_ms,
            positions: Stream::new("position"),
            attitudes: Stream::new("attitude"),
            gimbals: Stream::new("gimbal"),
        }
    }

    /// The ENU frame of the poses.
    pub fn frame(&self) -> &LocalFrame {
        &self.frame
    }

    /// Adds a position sample (GLOBAL_POSITION_INT).
    pub fn push_position(&mut self, time_boot_ms: u32, position: &Geodetic) -> bool {
        let enu = self.frame.enu_from_geodetic(position);
        self.positions.push(f64::from(time_boot_ms), enu)
    }

    /// Adds an attitude sample (`ned_from_body`).
    pub fn push_attitude(&mut self, time_boot_ms: u32, ned_from_body: UnitQuaternion<f64>) -> bool {
        self.attitudes.push(f64::from(time_boot_ms), ned_from_body)
    }

    /// Adds a gimbal sample.
    pub fn push_gimbal(&mut self, time_boot_ms: u32, gimbal: GimbalAngles) -> bool {
        self.gimbals.push(f64::from(time_boot_ms), gimbal)
    }

    /// Samples held per stream: (position, attitude, gimbal).
    pub fn len(&self) -> (usize, usize, usize) {
        (self.positions.len(), self.attitudes.len(), self.gimbals.len())
    }

    /// Whether no position has been received yet.
    pub fn is_empty(&self) -> bool {
        self.positions.len() == 0
    }

    /// The vehicle time of the newest position sample, ms: "now" on the
    /// vehicle's clock, which exposure times are on too.
    pub fn latest_position_ms(&self) -> Option<f64> {
        self.positions.samples.back().map(|s| s.time_ms)
    }

    /// The vehicle pose at `time_boot_ms` (vehicle clock, fractional ms).
    pub fn vehicle_at(&self, time_boot_ms: f64) -> Result<VehiclePose, SyncError> {
        let position_enu_m = self.positions.smoothed(time_boot_ms, SMOOTHING_HALF_WINDOW_MS, self.max_gap_ms)?;
        let (qa, qb, tq) = self.attitudes.around(time_boot_ms, self.max_gap_ms)?;
        Ok(VehiclePose { position_enu_m, ned_from_body: qa.slerp(&qb, tq) })
    }

    /// The camera pose at exposure `time_boot_ms`. The gimbal is the latest
    /// report at or before then (it moves between rings, not during shots);
    /// with none yet, `commanded` (the mission's gimbal item) stands in.
    pub fn camera_at(&self, time_boot_ms: f64, commanded: GimbalAngles) -> Result<CameraPose, SyncError> {
        let vehicle = self.vehicle_at(time_boot_ms)?;
        let gimbal = self.gimbals.latest_at(time_boot_ms).unwrap_or(commanded);
        Ok(camera_pose(&vehicle, gimbal, &self.mount, &self.frame))
    }
}

/// ENU ← NED for vectors.
fn enu_from_ned(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// The heading (degrees clockwise from north) of a body attitude.
pub fn heading_deg(ned_from_body: &UnitQuaternion<f64>) -> f64 {
    let forward_ned = ned_from_body * Vector3::x();
    forward_ned.y.atan2(forward_ned.x).to_degrees().rem_euclid(360.0)
}

/// The camera pose of a vehicle pose: mount offset turned by the attitude,
/// heading plus gimbal yaw, gimbal pitch, no roll (stabilised gimbal).
pub fn camera_pose(vehicle: &VehiclePose, gimbal: GimbalAngles, mount: &Mount, frame: &LocalFrame) -> CameraPose {
    let offset_enu = enu_from_ned(&(vehicle.ned_from_body * mount.offset_frd_m));
    let centre = vehicle.position_enu_m + offset_enu;
    let yaw_deg = heading_deg(&vehicle.ned_from_body) + gimbal.yaw_deg;
    let rotation = UnitQuaternion::from_rotation_matrix(&world_from_camera_rotation(yaw_deg, gimbal.pitch_deg));
    CameraPose {
        enu_from_camera: Isometry3::from_parts(Translation3::from(centre), rotation),
        geodetic: frame.geodetic_from_enu(&centre),
        gimbal,
    }
}

/// The camera orientation CAMERA_IMAGE_CAPTURED reports (`q`: camera FRD —
/// x optical axis, y right, z down — relative to NED) as ENU ← OpenCV camera.
pub fn enu_from_camera_of_message_q(q_wxyz: [f32; 4]) -> UnitQuaternion<f64> {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(q_wxyz[0]),
        f64::from(q_wxyz[1]),
        f64::from(q_wxyz[2]),
        f64::from(q_wxyz[3]),
    ));
    let forward = enu_from_ned(&(q * Vector3::x()));
    let right = enu_from_ned(&(q * Vector3::y()));
    let down = enu_from_ned(&(q * Vector3::z()));
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(
        &[right, down, forward],
    )))
}

/// How far apart two estimates of one exposure are: centre distance in
/// metres and optical-axis angle in degrees.
pub fn residual(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let distance_m = (a.translation.vector - b.translation.vector).norm();
    let fa = a.rotation * Vector3::z();
    let fb = b.rotation * Vector3::z();
    let angle_deg = fa.dot(&fb).clamp(-1.0, 1.0).acos().to_degrees();
    (distance_m, angle_deg)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ORIGIN: Geodetic = Geodetic { lat_deg: 47.3979, lon_deg: 8.546, alt_amsl_m: 488.0 };

    fn buffer() -> PoseBuffer {
        PoseBuffer::new(LocalFrame::new(ORIGIN), Mount { offset_frd_m: Vector3::new(0.1, 0.0, 0.05) }, 200.0)
    }

    fn yaw(deg: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(0.0, 0.0, deg.to_radians())
    }

    #[test]
    fn position_is_interpolated_between_samples_on_the_vehicle_clock() {
        let mut b = buffer();
        let frame = LocalFrame::new(ORIGIN);
        b.push_position(1000, &frame.geodetic_from_enu(&Vector3::new(0.0, 0.0, 10.0)));
        b.push_position(1020, &frame.geodetic_from_enu(&Vector3::new(0.06, 0.0, 10.0)));
        b.push_attitude(1000, yaw(0.0));
        b.push_attitude(1020, yaw(10.0));
        let v = b.vehicle_at(1005.0).unwrap();
        assert!((v.position_enu_m.x - 0.015).abs() < 1e-6, "{v:?}");
        assert!((heading_deg(&v.ned_from_body) - 2.5).abs() < 1e-6);
    }

    /// An accelerating track: east 2 m/s plus 1.5 m/s², north 0.5 m/s, up 10 m.
    fn track_enu_m(time_ms: f64) -> Vector3<f64> {
        let t = (time_ms - 1000.0) / 1000.0;
        Vector3::new(2.0 * t + 0.75 * t * t, 0.5 * t, 10.0)
    }

    /// Positions of `track_enu_m` every 17–23 ms, plus white Gaussian noise
    /// of `noise_m` on each axis, and a level attitude, from 1000 to `end_ms`.
    fn tracked(end_ms: u32, noise_m: f64) -> PoseBuffer {
        let mut b = buffer();
        let frame = LocalFrame::new(ORIGIN);
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut time_ms = 1000u32;
        while time_ms <= end_ms {
            let e = rng.gaussian_vector(noise_m);
            b.push_position(time_ms, &frame.geodetic_from_enu(&(track_enu_m(f64::from(time_ms)) + e)));
            b.push_attitude(time_ms, yaw(0.0));
            time_ms += 17 + rng.below(7) as u32;
        }
        b
    }

    #[test]
    fn a_constantly_accelerating_track_is_followed_exactly_by_the_position_fit() {
        let b = tracked(3000, 0.0);
        for time_ms in [1300.0, 1512.5, 2000.0, 2700.25] {
            let v = b.vehicle_at(time_ms).unwrap();
            let error_m = (v.position_enu_m - track_enu_m(time_ms)).norm();
            assert!(error_m < 1e-6, "at {time_ms} ms: {error_m} m");
        }
    }

    #[test]
    fn white_position_noise_comes_out_at_under_half_its_size() {
        let noise_m = 0.01;
        let b = tracked(20_000, noise_m);
        let instants: Vec<f64> = (0..400).map(|i| 1500.0 + 45.3 * f64::from(i)).collect();
        let squared: f64 = instants
            .iter()
            .map(|&t| (b.vehicle_at(t).unwrap().position_enu_m - track_enu_m(t)).norm_squared() / 3.0)
            .sum();
        let rms_m = (squared / instants.len() as f64).sqrt();
        // Interpolating two noisy neighbours keeps 70–100 % of the noise; a
        // quadratic over ~25 samples keeps about a third.
        assert!(rms_m < 0.45 * noise_m, "rms error per axis {rms_m} m for {noise_m} m of noise");
    }

    #[test]
    fn near_the_newest_sample_the_neighbours_are_interpolated_rather_than_a_fit_extrapolated() {
        let b = tracked(3000, 0.0);
        let newest_ms = b.positions.samples.back().unwrap().time_ms;
        let before = b.positions.samples[b.positions.samples.len() - 2];
        let time_ms = 0.5 * (before.time_ms + newest_ms);
        let expected = before.value.lerp(&b.positions.samples.back().unwrap().value, 0.5);
        let v = b.vehicle_at(time_ms).unwrap();
        assert!((v.position_enu_m - expected).norm() < 1e-12, "{} vs {expected}", v.position_enu_m);
    }

    #[test]
    fn samples_across_a_gap_do_not_enter_the_position_fit() {
        // Gaps over 100 ms are not bridged.
        let mut b = PoseBuffer::new(LocalFrame::new(ORIGIN), Mount { offset_frd_m: Vector3::zeros() }, 100.0);
        let frame = LocalFrame::new(ORIGIN);
        // A metre off before a 160 ms gap, within the fit's half-window.
        for time_ms in (1000..=1400).step_by(20) {
            let p = track_enu_m(f64::from(time_ms)) + Vector3::new(1.0, 0.0, 0.0);
            b.push_position(time_ms, &frame.geodetic_from_enu(&p));
            b.push_attitude(time_ms, yaw(0.0));
        }
        for time_ms in (1560..=2400).step_by(20) {
            b.push_position(time_ms, &frame.geodetic_from_enu(&track_enu_m(f64::from(time_ms))));
            b.push_attitude(time_ms, yaw(0.0));
        }
        // 60 ms of samples on the near side of the gap: a fit over 7.
        let v = b.vehicle_at(1620.0).unwrap();
        assert!((v.position_enu_m - track_enu_m(1620.0)).norm() < 1e-6, "{}", v.position_enu_m);
    }

    #[test]
    fn an_instant_outside_the_history_or_across_a_gap_is_refused() {
        let mut b = buffer();
        b.push_position(1000, &ORIGIN);
        b.push_position(1500, &ORIGIN);
        b.push_attitude(1000, yaw(0.0));
        b.push_attitude(1500, yaw(0.0));
        assert!(matches!(b.vehicle_at(900.0), Err(SyncError::OutOfRange { .. })));
        assert!(matches!(b.vehicle_at(1200.0), Err(SyncError::Gap { gap_ms, .. }) if gap_ms == 500.0));
    }

    #[test]
    fn late_or_duplicate_samples_are_dropped() {
        let mut b = buffer();
        assert!(b.push_position(1000, &ORIGIN));
        assert!(!b.push_position(1000, &ORIGIN));
        assert!(!b.push_position(990, &ORIGIN));
        assert_eq!(b.len().0, 1);
    }

    #[test]
    fn the_camera_looks_along_heading_plus_gimbal_yaw_at_gimbal_pitch_with_the_mount_offset_turned() {
        let frame = LocalFrame::new(ORIGIN);
        // Heading east (90°), level.
        let vehicle = VehiclePose { position_enu_m: Vector3::new(1.0, 2.0, 10.0), ned_from_body: yaw(90.0) };
        let mount = Mount { offset_frd_m: Vector3::new(0.1, 0.0, 0.05) };
        let pose = camera_pose(&vehicle, GimbalAngles { pitch_deg: -30.0, yaw_deg: 0.0 }, &mount, &frame);
        let c = pose.enu_from_camera.translation.vector;
        // 10 cm forward = east, 5 cm down.
        assert!((c - Vector3::new(1.1, 2.0, 9.95)).norm() < 1e-9, "{c}");
        let f = pose.forward_enu();
        let expected = Vector3::new(30f64.to_radians().cos(), 0.0, -(30f64.to_radians().sin()));
        assert!((f - expected).norm() < 1e-9, "{f}");
    }

    #[test]
    fn the_camera_message_quaternion_maps_to_the_same_axes_as_our_model() {
        let frame = LocalFrame::new(ORIGIN);
        let vehicle = VehiclePose { position_enu_m: Vector3::zeros(), ned_from_body: yaw(37.0) };
        let mount = Mount { offset_frd_m: Vector3::zeros() };
        let pose = camera_pose(&vehicle, GimbalAngles { pitch_deg: -20.0, yaw_deg: 5.0 }, &mount, &frame);
        // The message's q is camera FRD (forward, right, down) relative to NED.
        let r = pose.enu_from_camera.rotation.to_rotation_matrix();
        let ned = |v: Vector3<f64>| Vector3::new(v.y, v.x, -v.z);
        let m = nalgebra::Matrix3::from_columns(&[
            ned(r.matrix().column(2).into_owned()),
            ned(r.matrix().column(0).into_owned()),
            ned(r.matrix().column(1).into_owned()),
        ]);
        let q = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m));
        let back = enu_from_camera_of_message_q([q.w as f32, q.i as f32, q.j as f32, q.k as f32]);
        assert!(back.angle_to(&pose.enu_from_camera.rotation).to_degrees() < 1e-4);
    }

    #[test]
    fn residual_is_centre_distance_and_optical_axis_angle() {
        let a = Isometry3::identity();
        let b = Isometry3::from_parts(
            Translation3::new(0.03, 0.04, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 2f64.to_radians(), 0.0),
        );
        let (d, angle) = residual(&a, &b);
        assert!((d - 0.05).abs() < 1e-12);
        assert!((angle - 2.0).abs() < 1e-9);
    }
}
