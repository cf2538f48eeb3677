//! Geodesy and frame conventions, defined once for the whole crate.
//!
//! * WGS84 geodetic (latitude, longitude in degrees; altitude in metres) ⇄
//!   Earth-centred Earth-fixed (ECEF) ⇄ local East-North-Up (ENU) about an
//!   origin — the structure's base centre, which is the world frame of every
//!   mission, capture and model.
//! * Altitudes are carried as `alt_amsl_m`. The ENU conversion treats them as
//!   heights above the ellipsoid: over an inspection site (a few hundred
//!   metres) the geoid undulation is constant to millimetres, so it cancels
//!   in local coordinates, and the same value comes back out.
//! * Headings are degrees clockwise from true north (`yaw_deg`, as MAVLink
//!   NAV_WAYPOINT param 4 and MAVSDK use them); camera pitch is degrees above
//!   the horizon (negative looks down, -90 is nadir).
//! * Camera axes are OpenCV's: x right, y down, z forward. Other conventions
//!   (MAVLink NED, nerfstudio's OpenGL camera) are converted where they are
//!   read or written, never here.
//!
//! This module is pure: no I/O, no time.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// WGS84 semi-major axis.
const WGS84_A_M: f64 = 6_378_137.0;
/// WGS84 flattening.
const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// A point on the Earth: WGS84 latitude/longitude and altitude.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geodetic {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_amsl_m: f64,
}

impl Geodetic {
    /// Earth-centred Earth-fixed coordinates in metres.
    pub fn to_ecef(&self) -> Vector3<f64> {
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let (lat, lon) = (self.lat_deg.to_radians(), self.lon_deg.to_radians());
        let n = WGS84_A_M / (1.0 - e2 * lat.sin().powi(2)).sqrt();
        Vector3::new(
            (n + self.alt_amsl_m) * lat.cos() * lon.cos(),
            (n + self.alt_amsl_m) * lat.cos() * lon.sin(),
            (n * (1.0 - e2) + self.alt_amsl_m) * lat.sin(),
        )
    }

    /// Inverse of [`Geodetic::to_ecef`] (Bowring's iteration; converges to
    /// well under a millimetre in a few rounds for any terrestrial point).
    pub fn from_ecef(ecef_m: &Vector3<f64>) -> Self {
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let p = (ecef_m.x * ecef_m.x + ecef_m.y * ecef_m.y).sqrt();
        let lon = ecef_m.y.atan2(ecef_m.x);
        let mut lat = ecef_m.z.atan2(p * (1.0 - e2));
        let mut alt = 0.0;
        for _ in 0..6 {
            let n = WGS84_A_M / (1.0 - e2 * lat.sin().powi(2)).sqrt();
            alt = if lat.cos().abs() > 1e-9 { p / lat.cos() - n } else { ecef_m.z.abs() - n * (1.0 - e2) };
            lat = ecef_m.z.atan2(p * (1.0 - e2 * n / (n + alt)));
        }
        Geodetic { lat_deg: lat.to_degrees(), lon_deg: lon.to_degrees(), alt_amsl_m: alt }
    }

    /// True when every coordinate is finite and latitude/longitude are in range.
    pub fn is_valid(&self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_amsl_m.is_finite()
            && (-90.0..=90.0).contains(&self.lat_deg)
            && (-180.0..=180.0).contains(&self.lon_deg)
    }
}

/// UTM coordinates (WGS84) of `point` in `zone` (1–60, northern or
/// southern hemisphere by the sign of the latitude): easting, northing
/// (false northing 10 000 km in the south) and the altitude unchanged, metres.
pub fn utm_from_geodetic(point: &Geodetic, zone: u8) -> Vector3<f64> {
    let (northing, easting, _convergence) = utm::to_utm_wgs84(point.lat_deg, point.lon_deg, zone);
    Vector3::new(easting, northing, point.alt_amsl_m)
}

/// A local East-North-Up frame tangent to the ellipsoid at `origin`.
#[derive(Debug, Clone)]
pub struct LocalFrame {
    origin: Geodetic,
    origin_ecef_m: Vector3<f64>,
    enu_from_ecef: Matrix3<f64>,
}

impl LocalFrame {
    /// The ENU frame whose origin is `origin` (x east, y north, z up).
    pub fn new(origin: Geodetic) -> Self {
        let (lat, lon) = (origin.lat_deg.to_radians(), origin.lon_deg.to_radians());
        let (sl, cl) = lat.sin_cos();
        let (so, co) = lon.sin_cos();
        #[rustfmt::skip]
        let enu_from_ecef = Matrix3::new(
            -so,       co,      0.0,
            -sl * co, -sl * so, cl,
             cl * co,  cl * so, sl,
        );
        LocalFrame { origin, origin_ecef_m: origin.to_ecef(), enu_from_ecef }
    }

    /// The frame's origin.
    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// Local ENU metres of a geodetic point.
    pub fn enu_from_geodetic(&self, point: &Geodetic) -> Vector3<f64> {
        self.enu_from_ecef * (point.to_ecef() - self.origin_ecef_m)
    }

    /// Geodetic coordinates of a local ENU point.
    pub fn geodetic_from_enu(&self, enu_m: &Vector3<f64>) -> Geodetic {
        Geodetic::from_ecef(&(self.origin_ecef_m + self.enu_from_ecef.transpose() * enu_m))
    }
}

/// Unit vector in ENU of a horizontal heading (degrees clockwise from north).
pub fn horizontal_direction_enu(yaw_deg: f64) -> Vector3<f64> {
    let yaw = yaw_deg.to_radians();
    Vector3::new(yaw.sin(), yaw.cos(), 0.0)
}

/// Heading (degrees clockwise from north, in [0, 360)) of an ENU vector's
/// horizontal part.
pub fn yaw_deg_of(direction_enu: &Vector3<f64>) -> f64 {
    normalize_yaw_deg(direction_enu.x.atan2(direction_enu.y).to_degrees())
}

/// A heading folded into [0, 360) degrees (a hair below 360 becomes 0, so
/// north is always written as 0).
pub fn normalize_yaw_deg(yaw_deg: f64) -> f64 {
    let yaw = yaw_deg.rem_euclid(360.0);
    if yaw >= 360.0 - 1e-9 { 0.0 } else { yaw }
}

/// Orientation of a camera (OpenCV axes: x right, y down, z forward) that
/// looks along heading `yaw_deg` and elevation `pitch_deg` (negative down)
/// with no roll: the columns are the camera's right, down and forward axes in
/// ENU. Nadir views (pitch -90) keep `yaw_deg` as the direction the top of the
/// image points to.
pub fn world_from_camera_rotation(yaw_deg: f64, pitch_deg: f64) -> Rotation3<f64> {
    let (yaw, pitch) = (yaw_deg.to_radians(), pitch_deg.to_radians());
    let forward = Vector3::new(yaw.sin() * pitch.cos(), yaw.cos() * pitch.cos(), pitch.sin());
    let right = Vector3::new(yaw.cos(), -yaw.sin(), 0.0);
    let down = forward.cross(&right);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ZURICH: Geodetic = Geodetic { lat_deg: 47.397742, lon_deg: 8.545594, alt_amsl_m: 488.0 };

    #[test]
    fn utm_coordinates_match_an_independent_transverse_mercator_computation() {
        // Zürich, 47.397742 N 8.545594 E, in zone 32: 465 710.76 E,
        // 5 249 465.36 N by Krüger's series to n³ (Karney 2011), computed
        // independently of the crate.
        let utm = utm_from_geodetic(&ZURICH, 32);
        assert!((utm.x - 465_710.76).abs() < 0.05 && (utm.y - 5_249_465.36).abs() < 0.05, "{utm}");
        assert_eq!(utm.z, ZURICH.alt_amsl_m);
    }

    #[test]
    fn geodetic_survives_a_round_trip_through_ecef_to_a_millimetre() {
        for point in [
            ZURICH,
            Geodetic { lat_deg: -33.9, lon_deg: 151.2, alt_amsl_m: 12.0 },
            Geodetic { lat_deg: 89.9, lon_deg: -179.0, alt_amsl_m: 3000.0 },
        ] {
            let back = Geodetic::from_ecef(&point.to_ecef());
            assert!((back.lat_deg - point.lat_deg).abs() < 1e-8, "{back:?}");
            assert!((back.lon_deg - point.lon_deg).abs() < 1e-8, "{back:?}");
            assert!((back.alt_amsl_m - point.alt_amsl_m).abs() < 1e-3, "{back:?}");
        }
    }

    #[test]
    fn enu_axes_point_east_north_and_up() {
        let frame = LocalFrame::new(ZURICH);
        let north = frame.geodetic_from_enu(&Vector3::new(0.0, 100.0, 0.0));
        let east = frame.geodetic_from_enu(&Vector3::new(100.0, 0.0, 0.0));
        let up = frame.geodetic_from_enu(&Vector3::new(0.0, 0.0, 100.0));
        assert!(north.lat_deg > ZURICH.lat_deg && (north.lon_deg - ZURICH.lon_deg).abs() < 1e-9);
        assert!(east.lon_deg > ZURICH.lon_deg);
        assert!((up.alt_amsl_m - 588.0).abs() < 1e-3);
        // 100 m north is about 0.0009 degrees of latitude.
        assert!((north.lat_deg - ZURICH.lat_deg - 100.0 / 111_195.0).abs() < 2e-6);
    }

    #[test]
    fn local_points_round_trip_through_geodetic_to_a_millimetre() {
        let frame = LocalFrame::new(ZURICH);
        let enu = Vector3::new(-220.5, 310.25, 57.0);
        let back = frame.enu_from_geodetic(&frame.geodetic_from_enu(&enu));
        assert!((back - enu).norm() < 1e-3, "{back:?}");
    }

    #[test]
    fn camera_rotation_follows_opencv_axes_and_heading() {
        // Looking north, level: right is east, down is -up, forward is north.
        let r = world_from_camera_rotation(0.0, 0.0);
        assert!((r * Vector3::x() - Vector3::x()).norm() < 1e-12);
        assert!((r * Vector3::y() + Vector3::z()).norm() < 1e-12);
        assert!((r * Vector3::z() - Vector3::y()).norm() < 1e-12);
        // Looking east, 30 degrees down.
        let r = world_from_camera_rotation(90.0, -30.0);
        let forward = r * Vector3::z();
        assert!((yaw_deg_of(&forward) - 90.0).abs() < 1e-9);
        assert!((forward.z - (-30f64).to_radians().sin()).abs() < 1e-12);
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
    }
}
