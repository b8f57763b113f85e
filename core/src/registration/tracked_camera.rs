//! The camera's pose from the EM sensor at its tip: the sensor's pose in the field generator's frame, carried
//! into the CT by the EM ↔ CT registration and onto the lens by the hand–eye calibration (`sensor_to_camera`).
//!
//! A 5-DoF coil reports its axis but not its roll about it, so the tracker's rotation carries an arbitrary roll
//! (NDI's: the minimal rotation from z to the axis). The roll the image recovers is a turn of the sensor's frame
//! about the coil's axis, and the lens, which sits off that axis, swings round it.

use nalgebra::{Isometry3, Point3, Vector3};

use super::roll::rolled;

/// The fixed transforms between the tracker, the CT and the lens.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerRig {
    /// Field generator → CT (LPS mm).
    pub fg_to_ct: Isometry3<f64>,
    /// EM sensor → camera (OpenCV axes): the sensor's pose in the camera's frame.
    pub sensor_to_camera: Isometry3<f64>,
}

impl TrackerRig {
    /// The sensor's pose in the CT from its pose in the field generator's frame.
    pub fn sensor_in_ct(&self, sensor_in_fg: &Isometry3<f64>) -> Isometry3<f64> {
        self.fg_to_ct * sensor_in_fg
    }

    /// Where the camera is, from the sensor's pose in the CT.
    pub fn camera_of_sensor(&self) -> Isometry3<f64> {
        self.sensor_to_camera.inverse()
    }

    /// The camera's pose in the CT with the sensor turned by `roll_deg` about its coil.
    pub fn camera_in_ct(&self, sensor_in_ct: &Isometry3<f64>, roll_deg: f64) -> Isometry3<f64> {
        rolled(sensor_in_ct, roll_deg) * self.camera_of_sensor()
    }

    /// The camera's pose when the roll is not known: the tracker's roll, with the lens put on the coil's axis at
    /// its distance along it, which is where it is on average over every roll (the lens sits off the axis, and
    /// with a wrong roll it would be drawn on the wrong side of it).
    pub fn camera_without_roll(&self, sensor_in_ct: &Isometry3<f64>) -> Isometry3<f64> {
        let mut pose = self.camera_in_ct(sensor_in_ct, 0.0);
        let along = self.camera_of_sensor().translation.vector.z;
        pose.translation.vector = (sensor_in_ct * Point3::new(0.0, 0.0, along)).coords;
        pose
    }

    /// A point in the field generator's frame, in the CT.
    pub fn point_in_ct(&self, fg: &Vector3<f64>) -> Point3<f64> {
        self.fg_to_ct * Point3::from(*fg)
    }
}

/// The roll of `estimate` about its own view axis relative to `truth`, degrees in (−180°, 180°]: the twist
/// about z of the rotation between them (their view axes aligned first), so that a tilt counts as no roll.
pub fn roll_between(truth: &Isometry3<f64>, estimate: &Isometry3<f64>) -> f64 {
    let q = (truth.rotation.inverse() * estimate.rotation).into_inner();
    let twist = 2.0 * q.k.atan2(q.w);
    super::roll::wrap_degrees(twist.to_degrees())
}

/// The angle between two poses' view axes (their z), degrees.
pub fn view_angle_between(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let (u, v) = (a.rotation * Vector3::z(), b.rotation * Vector3::z());
    u.dot(&v).clamp(-1.0, 1.0).acos().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn rolling_the_sensor_swings_an_offset_lens_about_the_coil() {
        let rig = TrackerRig {
            fg_to_ct: Isometry3::from_parts(
                Translation3::new(10.0, 180.0, -90.0),
                UnitQuaternion::from_euler_angles(1.57, 0.0, 0.1),
            ),
            sensor_to_camera: Isometry3::from_parts(
                Translation3::new(1.2, 0.0, -5.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
            ),
        };
        let sensor = rig.sensor_in_ct(&Isometry3::translation(5.0, -20.0, 140.0));
        let a = rig.camera_in_ct(&sensor, 0.0);
        let b = rig.camera_in_ct(&sensor, 180.0);
        // The lens is 1.2 mm off the coil's axis: half a turn moves it 2.4 mm, and turns it by 180° about its view.
        let moved = (a.translation.vector - b.translation.vector).norm();
        assert!((moved - 2.4).abs() < 1e-9, "{moved}");
        assert!((roll_between(&a, &b).abs() - 180.0).abs() < 1e-6);
        assert!(view_angle_between(&a, &b) < 1e-6);
        let c = rig.camera_in_ct(&sensor, -30.0);
        assert!((roll_between(&a, &c) + 30.0).abs() < 1e-6);
        // A tilt is no roll.
        let tilted = a * Isometry3::rotation(Vector3::x() * 0.1);
        assert!(roll_between(&a, &tilted).abs() < 1e-9);
        assert!((view_angle_between(&a, &tilted) - 0.1f64.to_degrees()).abs() < 1e-9);
    }
}
