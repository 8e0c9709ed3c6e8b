//! The local frame's origin on the globe.

use nalgebra::Vector3;

/// The local frame's origin on the globe, for the global mission frames and
/// GLOBAL_POSITION_INT. A flat-earth projection is exact enough over a flying field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoOrigin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude above mean sea level, m.
    pub alt_m: f64,
}

impl GeoOrigin {
    /// PX4's SITL home (Zürich, 488 m above sea level), also sim-bridge's default `--home`.
    pub const PX4_SITL_HOME: GeoOrigin = GeoOrigin {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };
}

const EARTH_RADIUS_M: f64 = 6_371_000.0;

impl GeoOrigin {
    /// A stand-in origin where only relative altitudes matter.
    pub const ZERO: GeoOrigin = GeoOrigin {
        lat_deg: 0.0,
        lon_deg: 0.0,
        alt_m: 0.0,
    };

    /// NED position of a point with altitude above the origin (`rel_alt_m`, up).
    pub fn to_ned(&self, lat_deg: f64, lon_deg: f64, rel_alt_m: f64) -> Vector3<f64> {
        let n = (lat_deg - self.lat_deg).to_radians() * EARTH_RADIUS_M;
        let e = (lon_deg - self.lon_deg).to_radians()
            * EARTH_RADIUS_M
            * self.lat_deg.to_radians().cos();
        Vector3::new(n, e, -rel_alt_m)
    }

    /// (lat, lon, altitude above the origin) of a NED position.
    pub fn to_global(&self, ned: &Vector3<f64>) -> (f64, f64, f64) {
        let lat = self.lat_deg + (ned.x / EARTH_RADIUS_M).to_degrees();
        let lon = self.lon_deg
            + (ned.y / (EARTH_RADIUS_M * self.lat_deg.to_radians().cos())).to_degrees();
        (lat, lon, -ned.z)
    }
}
