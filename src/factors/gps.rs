//! Satellite positioning: a fix of the position of an antenna on the body
//! ([`GpsFactor`]), in a local east-north-up frame made from geodetic coordinates
//! ([`LocalTangentPlane`]).
//!
//! `r = p + R l − z` for the antenna's lever arm `l` in the body frame; under the right
//! perturbation of the pose, `∂r/∂ρ = R`, `∂r/∂φ = −R [l]ₓ`.

use nalgebra::{Matrix3, Vector3};

use super::between::expect_pose3;
use crate::geometry::so3::hat;
use crate::graph::{Factor, FactorError, Key, Variable};

/// WGS-84's semi-major axis (m) and flattening.
const WGS84_A: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// Earth-centred, earth-fixed coordinates (m) of a WGS-84 latitude, longitude (degrees) and
/// height above the ellipsoid (m): `N = a/√(1 − e² sin²φ)`,
/// `[(N + h) cos φ cos λ, (N + h) cos φ sin λ, (N (1 − e²) + h) sin φ]`.
pub fn geodetic_to_ecef(latitude: f64, longitude: f64, height: f64) -> Vector3<f64> {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let (phi, lambda) = (latitude.to_radians(), longitude.to_radians());
    let n = WGS84_A / (1.0 - e2 * phi.sin().powi(2)).sqrt();
    Vector3::new(
        (n + height) * phi.cos() * lambda.cos(),
        (n + height) * phi.cos() * lambda.sin(),
        (n * (1.0 - e2) + height) * phi.sin(),
    )
}

/// The WGS-84 latitude, longitude (degrees) and height (m) of earth-centred coordinates, the
/// inverse of [`geodetic_to_ecef`], by fixed-point iteration on the latitude (converged to
/// double precision in a few steps anywhere off the earth's centre).
pub fn ecef_to_geodetic(ecef: &Vector3<f64>) -> (f64, f64, f64) {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let p = ecef.x.hypot(ecef.y);
    let longitude = ecef.y.atan2(ecef.x);
    let mut latitude = ecef.z.atan2(p * (1.0 - e2));
    let mut height = 0.0;
    for _ in 0..50 {
        let n = WGS84_A / (1.0 - e2 * latitude.sin().powi(2)).sqrt();
        // Near the poles the height from z, elsewhere from the distance to the axis.
        height = if latitude.cos().abs() > 0.5 {
            p / latitude.cos() - n
        } else {
            ecef.z / latitude.sin() - n * (1.0 - e2)
        };
        let next = ecef.z.atan2(p * (1.0 - e2 * n / (n + height)));
        let done = (next - latitude).abs() < 1e-15;
        latitude = next;
        if done {
            break;
        }
    }
    (latitude.to_degrees(), longitude.to_degrees(), height)
}

/// A local east-north-up frame at a geodetic origin, for GPS fixes as positions in metres.
///
/// ```
/// use tether::factors::LocalTangentPlane;
///
/// let plane = LocalTangentPlane::new(49.0, 8.4, 110.0);
/// assert!(plane.enu(49.0, 8.4, 110.0).norm() < 1e-9);
/// let north = plane.enu(49.0 + 1e-5, 8.4, 110.0);
/// assert!((north.y - 1.1119).abs() < 1e-3 && north.x.abs() < 1e-6);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalTangentPlane {
    origin: Vector3<f64>,
    /// Rows: east, north, up in ECEF.
    ecef_to_enu: Matrix3<f64>,
}

impl LocalTangentPlane {
    /// The frame at latitude, longitude (degrees) and height (m).
    pub fn new(latitude: f64, longitude: f64, height: f64) -> Self {
        let (phi, lambda) = (latitude.to_radians(), longitude.to_radians());
        let (sp, cp, sl, cl) = (phi.sin(), phi.cos(), lambda.sin(), lambda.cos());
        Self {
            origin: geodetic_to_ecef(latitude, longitude, height),
            ecef_to_enu: Matrix3::new(-sl, cl, 0.0, -sp * cl, -sp * sl, cp, cp * cl, cp * sl, sp),
        }
    }

    /// The geodetic latitude, longitude (degrees) and height (m) of east, north, up
    /// coordinates: the inverse of [`enu`](Self::enu).
    pub fn geodetic(&self, enu: &Vector3<f64>) -> (f64, f64, f64) {
        ecef_to_geodetic(&(self.origin + self.ecef_to_enu.transpose() * enu))
    }

    /// The east, north, up coordinates (m) of a geodetic point.
    pub fn enu(&self, latitude: f64, longitude: f64, height: f64) -> Vector3<f64> {
        self.ecef_to_enu * (geodetic_to_ecef(latitude, longitude, height) - self.origin)
    }
}

/// A GPS position fix in the local navigation frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GpsFix {
    /// Seconds.
    pub t: f64,
    /// The antenna's measured position (m).
    pub position: Vector3<f64>,
    /// Its standard deviation on each axis (m).
    pub sigma: f64,
}

/// A position fix `z` of an antenna at lever arm `l` on a `Pose3` (GTSAM's `GPSFactor` with a
/// lever arm, `GPSFactorArm`): `r = p + R l − z`.
#[derive(Clone, Debug)]
pub struct GpsFactor {
    keys: [Key; 1],
    measurement: Vector3<f64>,
    lever_arm: Vector3<f64>,
    information: Matrix3<f64>,
}

impl GpsFactor {
    /// The fix `measurement` (navigation frame) of the antenna at `lever_arm` (body frame) on
    /// `pose`.
    pub fn new(
        pose: Key,
        measurement: Vector3<f64>,
        lever_arm: Vector3<f64>,
        information: Matrix3<f64>,
    ) -> Self {
        Self {
            keys: [pose],
            measurement,
            lever_arm,
            information,
        }
    }

    /// A fix with the standard deviation `sigma` (m) on each axis: `Ω = I/σ²`.
    pub fn isotropic(
        pose: Key,
        measurement: Vector3<f64>,
        lever_arm: Vector3<f64>,
        sigma: f64,
    ) -> Self {
        Self::new(
            pose,
            measurement,
            lever_arm,
            Matrix3::identity() / (sigma * sigma),
        )
    }

    /// The measured position `z`.
    pub fn measurement(&self) -> &Vector3<f64> {
        &self.measurement
    }
}

impl Factor for GpsFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        3
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let x = expect_pose3(vars, 0)?;
        r.copy_from_slice((x.act(&self.lever_arm) - self.measurement).as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let x = expect_pose3(vars, 0)?;
        r.copy_from_slice((x.act(&self.lever_arm) - self.measurement).as_slice());
        let rot = x.rotation_matrix();
        jacobian[..9].copy_from_slice(rot.as_slice());
        jacobian[9..].copy_from_slice((-rot * hat(&self.lever_arm)).as_slice());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::{VectorBetween, VectorPrior};
    use crate::geometry::SE3;
    use crate::graph::{VectorValue, check_jacobians};
    use nalgebra::Vector6;

    #[test]
    fn gps_jacobians_and_residual() {
        let x = SE3::exp(&Vector6::new(1.0, -2.0, 3.0, 0.4, -0.7, 1.1));
        let arm = Vector3::new(0.5, -0.2, 1.3);
        let z = x.act(&arm) + Vector3::new(0.1, 0.2, -0.3);
        let f = GpsFactor::isotropic(Key(0), z, arm, 0.5);
        let vars = [Variable::Pose3(x)];
        let mut r = [0.0; 3];
        f.residual(&vars, &mut r).unwrap();
        assert!((Vector3::from(r) - Vector3::new(-0.1, -0.2, 0.3)).norm() < 1e-12);
        assert!(check_jacobians(&f, &vars).unwrap().passes(1e-8));
    }

    #[test]
    fn enu_of_the_equator_and_a_pole_follows_the_ellipsoid() {
        // On the equator, east along the circle of radius a; at the north pole, up along the
        // semi-minor axis b = a (1 − f).
        let plane = LocalTangentPlane::new(0.0, 0.0, 0.0);
        let east = plane.enu(0.0, 0.001, 0.0);
        let angle = 0.001f64.to_radians();
        assert!((east.x - WGS84_A * angle.sin()).abs() < 1e-6);
        assert!((east.z - WGS84_A * (angle.cos() - 1.0)).abs() < 1e-6 && east.y.abs() < 1e-9);
        let b = WGS84_A * (1.0 - WGS84_F);
        assert!((geodetic_to_ecef(90.0, 0.0, 10.0).z - (b + 10.0)).abs() < 1e-6);
        let up = LocalTangentPlane::new(45.0, 10.0, 0.0).enu(45.0, 10.0, 25.0);
        assert!((up - Vector3::new(0.0, 0.0, 25.0)).norm() < 1e-8);
    }

    #[test]
    fn geodetic_and_enu_round_trip() {
        for (lat, lon, h) in [
            (49.0, 8.4, 110.0),
            (-33.9, 151.2, 20.0),
            (89.9, -120.0, 3000.0),
            (0.0, 180.0, -50.0),
        ] {
            let plane = LocalTangentPlane::new(lat, lon, h);
            for enu in [
                Vector3::new(120.0, -340.0, 15.0),
                Vector3::new(-5000.0, 2500.0, -30.0),
            ] {
                let (la, lo, hh) = plane.geodetic(&enu);
                assert!(
                    (plane.enu(la, lo, hh) - enu).norm() < 1e-6,
                    "{lat} {lon}: {enu}"
                );
            }
            let (la, lo, hh) = ecef_to_geodetic(&geodetic_to_ecef(lat, lon, h));
            assert!((la - lat).abs() < 1e-11 && (lo - lon).abs() < 1e-11 && (hh - h).abs() < 1e-6);
        }
    }

    #[test]
    fn vector_factors_have_their_jacobians() {
        let v = |c: &[f64]| Variable::Vector(VectorValue::new(c).unwrap());
        let prior = VectorPrior::new(Key(0), &[1.0, 2.0, 3.0], Matrix3::identity().as_slice());
        let vars = [v(&[1.5, 2.0, 2.0])];
        let mut r = [0.0; 3];
        prior.residual(&vars, &mut r).unwrap();
        assert_eq!(r, [0.5, 0.0, -1.0]);
        assert!(check_jacobians(&prior, &vars).unwrap().passes(1e-9));
        let walk = VectorBetween::new(Key(0), Key(1), &[0.1, 0.0], &[4.0, 0.0, 0.0, 4.0]);
        let vars = [v(&[1.0, 2.0]), v(&[1.5, 1.0])];
        let mut r = [0.0; 2];
        walk.residual(&vars, &mut r).unwrap();
        assert!((r[0] - 0.4).abs() < 1e-12 && (r[1] + 1.0).abs() < 1e-12);
        assert!(check_jacobians(&walk, &vars).unwrap().passes(1e-9));
        assert!(prior.residual(&[v(&[1.0, 2.0])], &mut [0.0; 3]).is_err());
    }
}
