//! A view direction as two numbers that can be auto-regressed: the rotation vector that turns a reference direction
//! onto it, which lies in the plane across the reference, in a fixed basis of that plane. Near the reference the
//! chart is nearly Euclidean (its coordinates are the angles away from the reference about two fixed axes); it
//! covers every direction but the opposite one, so a sequence's reference is taken near its middle.

use nalgebra::{Unit, UnitQuaternion, Vector2, Vector3};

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
        let turn = self.across * coordinates.x + self.up * coordinates.y;
        UnitQuaternion::from_scaled_axis(turn) * self.reference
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
}
