//! The simulator's geodesy: WGS84 geodetic ⇄ local East-North-Up about the
//! scene origin, through the `map_3d` crate — deliberately not the agent's
//! own implementation, so a geodesy mistake in one is caught by the other.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A geodetic position (WGS84; altitude treated as height above the
/// ellipsoid for the local conversion, reported as AMSL on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geodetic {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_amsl_m: f64,
}

/// Local ENU frame about an origin.
#[derive(Debug, Clone, Copy)]
pub struct Enu {
    origin: Geodetic,
}

impl Enu {
    /// The frame about `origin`.
    pub fn new(origin: Geodetic) -> Self {
        Enu { origin }
    }

    /// The origin.
    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// Geodetic position of a local point.
    pub fn to_geodetic(&self, enu_m: &Vector3<f64>) -> Geodetic {
        let o = self.origin;
        let (lat, lon, alt) = map_3d::enu2geodetic(
            enu_m.x,
            enu_m.y,
            enu_m.z,
            o.lat_deg.to_radians(),
            o.lon_deg.to_radians(),
            o.alt_amsl_m,
            map_3d::Ellipsoid::WGS84,
        );
        Geodetic { lat_deg: lat.to_degrees(), lon_deg: lon.to_degrees(), alt_amsl_m: alt }
    }

    /// Local point of a geodetic position.
    pub fn to_enu(&self, g: &Geodetic) -> Vector3<f64> {
        let o = self.origin;
        let (e, n, u) = map_3d::geodetic2enu(
            g.lat_deg.to_radians(),
            g.lon_deg.to_radians(),
            g.alt_amsl_m,
            o.lat_deg.to_radians(),
            o.lon_deg.to_radians(),
            o.alt_amsl_m,
            map_3d::Ellipsoid::WGS84,
        );
        Vector3::new(e, n, u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_points_round_trip_through_geodetic_to_a_millimetre() {
        let frame = Enu::new(Geodetic { lat_deg: 47.397742, lon_deg: 8.545594, alt_amsl_m: 488.0 });
        for p in [Vector3::new(0.0, 0.0, 0.0), Vector3::new(30.0, -40.0, 25.0), Vector3::new(-150.0, 80.0, 120.0)] {
            let back = frame.to_enu(&frame.to_geodetic(&p));
            assert!((back - p).norm() < 1e-3, "{p:?} -> {back:?}");
        }
        let north = frame.to_geodetic(&Vector3::new(0.0, 100.0, 0.0));
        assert!((north.lat_deg - 47.397742 - 100.0 / 111_195.0).abs() < 2e-6);
    }
}
