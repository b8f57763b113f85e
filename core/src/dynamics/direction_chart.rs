//! A view direction as two numbers that can be auto-regressed: the rotation vector that turns a reference direction
//! onto it, which lies in the plane across the reference, in a fixed basis of that plane. Near the reference the
//! chart is nearly Euclidean (its coordinates are the angles away from the reference about two fixed axes); it
//! covers every direction but the opposite one, so a sequence's reference is taken near its middle.

use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector2, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectionChart {
    reference: Unit<Vector3<f64>>,
    /// With the reference, a right-handed frame: `across × up = reference`.
    across: Vector3<f64>,
    up: Vector3<f64>,
}

impl DirectionChart {
    pub fn new(reference: &Unit<Vector3<f64>>) -> Self {
        // Any axis not along the reference gives the basis; the one it is least along, for accuracy.
        let r = reference.into_inner();
        let helper = if r.x.abs() <= r.y.abs() && r.x.abs() <= r.z.abs() {
            Vector3::x()
        } else if r.y.abs() <= r.z.abs() {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let across = helper.cross(&r).normalize();
        let up = r.cross(&across);
        Self {
            reference: *reference,
            across,
            up,
        }
    }

    pub fn reference(&self) -> Unit<Vector3<f64>> {
        self.reference
    }

    /// The chart's coordinates of `direction` (radians). The direction opposite the reference, which every turn of
    /// half a circle reaches, is given the one about `across`.
    pub fn coordinates(&self, direction: &Unit<Vector3<f64>>) -> Vector2<f64> {
        let r = self.reference.into_inner();
        let axis = r.cross(direction);
        let angle = axis.norm().atan2(r.dot(direction));
        let turn = match axis.try_normalize(1e-15) {
            Some(axis) => axis * angle,
            None if angle > 1.0 => self.across * angle,
            None => Vector3::zeros(),
        };
        Vector2::new(turn.dot(&self.across), turn.dot(&self.up))
    }

    /// The direction at `coordinates`.
    pub fn direction(&self, coordinates: &Vector2<f64>) -> Unit<Vector3<f64>> {
        self.turn(coordinates) * self.reference
    }

    fn turn(&self, coordinates: &Vector2<f64>) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(self.across * coordinates.x + self.up * coordinates.y)
    }

    /// A camera orientation (OpenCV axes: z the view) looking along the direction at `coordinates`, unrolled: the
    /// orientation whose axes are the chart's (`across`, `up`, `reference`), turned as the chart turns the
    /// reference onto the direction. Every orientation whose view the chart covers is this turned about its view
    /// by its [`roll`](Self::roll), and the roll so defined changes smoothly as the view moves, which a roll
    /// measured against a tracker's arbitrary reference (one that turns with the coil's axis) does not.
    pub fn unrolled(&self, coordinates: &Vector2<f64>) -> UnitQuaternion<f64> {
        let base = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            self.across,
            self.up,
            self.reference.into_inner(),
        ]));
        self.turn(coordinates) * UnitQuaternion::from_rotation_matrix(&base)
    }

    /// The turn about its own view (z) that takes the unrolled orientation of `rotation`'s view onto
    /// `rotation`, radians in (−π, π].
    pub fn roll(&self, rotation: &UnitQuaternion<f64>) -> f64 {
        let view = Unit::new_normalize(rotation * Vector3::z());
        let twist = self.unrolled(&self.coordinates(&view)).inverse() * rotation;
        let x = twist * Vector3::x();
        x.y.atan2(x.x)
    }

    /// The camera orientation looking along `coordinates`, turned by `roll` (radians) about its view.
    pub fn oriented(&self, coordinates: &Vector2<f64>, roll: f64) -> UnitQuaternion<f64> {
        self.unrolled(coordinates) * UnitQuaternion::from_scaled_axis(Vector3::z() * roll)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_go_to_their_coordinates_and_back() {
        for reference in [
            Vector3::z(),
            -Vector3::y(),
            Vector3::new(0.3, -0.8, 0.52),
            Vector3::new(1.0, 1e-9, 0.0),
        ] {
            let chart = DirectionChart::new(&Unit::new_normalize(reference));
            assert!(chart.coordinates(&chart.reference()).norm() < 1e-12);
            for (x, y) in [
                (0.1, 0.0),
                (0.0, -0.2),
                (0.7, 0.4),
                (-1.2, 1.5),
                (2.0, -2.2),
            ] {
                let coordinates = Vector2::new(x, y);
                let direction = chart.direction(&coordinates);
                // The angle from the reference is the coordinates' length.
                let angle = direction.angle(&chart.reference());
                assert!((angle - coordinates.norm()).abs() < 1e-12, "{angle}");
                let back = chart.coordinates(&direction);
                assert!(
                    (back - coordinates).norm() < 1e-9,
                    "{back} against {coordinates}"
                );
            }
        }
        // Opposite the reference: half a circle, about the chart's first axis.
        let chart = DirectionChart::new(&Vector3::z_axis());
        let opposite = chart.coordinates(&-Vector3::z_axis());
        assert!((opposite.norm() - std::f64::consts::PI).abs() < 1e-12);
        assert!((chart.direction(&opposite).into_inner() + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn an_orientation_is_its_view_and_its_roll() {
        let chart = DirectionChart::new(&Unit::new_normalize(Vector3::new(0.2, -0.9, 0.4)));
        for (x, y, roll) in [
            (0.0, 0.0, 0.0),
            (0.3, -0.1, 1.0),
            (-0.8, 0.6, -2.5),
            (1.4, 0.2, 3.1),
        ] {
            let c = Vector2::new(x, y);
            let q = chart.oriented(&c, roll);
            assert!((q * Vector3::z() - chart.direction(&c).into_inner()).norm() < 1e-12);
            assert!((chart.roll(&q) - roll).abs() < 1e-9, "{roll}");
        }
        // The unrolled orientation is a right-handed camera frame on the chart's axes.
        let q = chart.unrolled(&Vector2::zeros());
        assert!((q * Vector3::z() - chart.reference().into_inner()).norm() < 1e-12);
        assert!(((q * Vector3::x()).cross(&(q * Vector3::y())) - q * Vector3::z()).norm() < 1e-12);
        // A small move of the view moves the roll little: it is carried, not re-referenced.
        let a = chart.oriented(&Vector2::new(0.5, 0.5), 0.7);
        let tilted = UnitQuaternion::from_scaled_axis(a * Vector3::x() * 0.01) * a;
        assert!((chart.roll(&tilted) - 0.7).abs() < 0.02);
    }
}
