//! The phantom's airway tree, grown by the space-filling bifurcation model of Kitaoka, Takaki & Suki (J Appl
//! Physiol 87, 1999): each branch feeds a region of lung; the region is split in two by a plane through its
//! centroid that contains the branch, perpendicular to the parent's branching plane; the flow (here: the number
//! of region points) splits in ratio r; the children get diameters d·r^(1/n) (n = 2.8), branching angles from
//! the optimality rule of Kamiya & Togawa, and lengths of three diameters. The trachea and the two main bronchi
//! are placed by anatomy (right steeper, shorter and wider than left).
//!
//! Coordinates are CT (LPS) millimetres with the carina at the origin: x to the patient's left, y posterior,
//! z towards the head.

use nalgebra::{Point3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Kitaoka's diameter exponent.
const FLOW_EXPONENT: f64 = 2.8;

#[derive(Debug, Clone, serde::Serialize)]
pub struct Branch {
    pub id: usize,
    pub parent: Option<usize>,
    pub children: Vec<usize>,
    /// 0 for the trachea, 1 for the main bronchi, …
    pub generation: u32,
    /// Proximal and distal ends on the centerline, in the reference (undeformed) state.
    pub start: Point3<f64>,
    pub end: Point3<f64>,
    /// Lumen radius, mm.
    pub radius: f64,
    /// Airway wall thickness, mm.
    pub wall: f64,
    /// Lumen radius of the pulmonary artery that runs beside it (0 for the trachea).
    pub vessel_radius: f64,
    /// Unit vector from the centerline towards that artery.
    pub vessel_side: Vector3<f64>,
}

impl Branch {
    pub fn length(&self) -> f64 {
        (self.end - self.start).norm()
    }

    pub fn direction(&self) -> Vector3<f64> {
        (self.end - self.start).normalize()
    }
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct AirwayTree {
    /// Branch 0 is the trachea; children follow their parents.
    pub branches: Vec<Branch>,
}

/// How big a tree to grow.
#[derive(Debug, Clone, Copy)]
pub struct TreeOptions {
    /// Branches stop dividing at this generation.
    pub max_generation: u32,
    /// Or when a child's lumen diameter would fall below this, mm.
    pub min_diameter: f64,
    /// Points sampling each lung; a region with fewer than `min_region_points` is not divided.
    pub lung_points: usize,
    pub min_region_points: usize,
}

fn perpendicular(v: &Vector3<f64>) -> Vector3<f64> {
    let a = if v.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    v.cross(&a).normalize()
}

/// Kamiya & Togawa's optimal branching angle for the child that takes flow fraction `r`.
pub fn branching_angle(r: f64) -> f64 {
    let n = FLOW_EXPONENT;
    let cos = (1.0 + r.powf(4.0 / n) - (1.0 - r).powf(4.0 / n)) / (2.0 * r.powf(2.0 / n));
    cos.clamp(-1.0, 1.0).acos()
}

fn wall_thickness(diameter: f64) -> f64 {
    // Airway walls are roughly a tenth of the diameter plus a floor (trachea ~2 mm, small bronchi ~0.5 mm).
    0.1 * diameter + 0.3
}

fn lung_points(
    rng: &mut ChaCha8Rng,
    centre: Vector3<f64>,
    axes: Vector3<f64>,
    medial_x: f64,
    n: usize,
) -> Vec<Point3<f64>> {
    let mut points = Vec::with_capacity(n);
    while points.len() < n {
        let u = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if u.norm_squared() > 1.0 {
            continue;
        }
        let p = centre + u.component_mul(&axes);
        // Each lung stays on its own side of the mediastinum.
        if (medial_x < 0.0 && p.x > medial_x) || (medial_x > 0.0 && p.x < medial_x) {
            continue;
        }
        points.push(Point3::from(p));
    }
    points
}

struct Growing {
    branch: usize,
    region: Vec<Point3<f64>>,
    /// Normal of the plane the branch and its sibling lie in.
    plane_normal: Vector3<f64>,
}

impl AirwayTree {
    pub fn grow(rng: &mut ChaCha8Rng, options: &TreeOptions) -> AirwayTree {
        let mut branches = Vec::new();
        let trachea_diameter = rng.random_range(15.5..17.5);
        let trachea_length = rng.random_range(105.0..118.0);
        // The trachea runs down and slightly back to the carina.
        let trachea_dir = Vector3::new(0.0, 0.08, -1.0).normalize();
        let carina = Point3::origin();
        let push = |branches: &mut Vec<Branch>,
                    parent: Option<usize>,
                    generation,
                    start: Point3<f64>,
                    end: Point3<f64>,
                    diameter: f64,
                    side: Vector3<f64>| {
            let id = branches.len();
            branches.push(Branch {
                id,
                parent,
                children: Vec::new(),
                generation,
                start,
                end,
                radius: diameter / 2.0,
                wall: wall_thickness(diameter),
                vessel_radius: if generation == 0 {
                    0.0
                } else {
                    0.42 * diameter
                },
                vessel_side: side,
            });
            if let Some(p) = parent {
                branches[p].children.push(id);
            }
            id
        };
        let trachea = push(
            &mut branches,
            None,
            0,
            carina - trachea_dir * trachea_length,
            carina,
            trachea_diameter,
            Vector3::y(),
        );
        // Main bronchi in the coronal plane: right (−x) 25° off the tracheal axis, shorter and wider; left (+x)
        // 45°, about twice as long.
        let coronal_normal = Vector3::y();
        let tilt = |angle_deg: f64, towards: Vector3<f64>| {
            let axis = Unit::new_normalize(trachea_dir.cross(&towards));
            UnitQuaternion::from_axis_angle(&axis, angle_deg.to_radians()) * trachea_dir
        };
        let right_dir = tilt(rng.random_range(22.0..28.0), -Vector3::x());
        let left_dir = tilt(rng.random_range(40.0..48.0), Vector3::x());
        let right_d = trachea_diameter * rng.random_range(0.76..0.82);
        let left_d = trachea_diameter * rng.random_range(0.66..0.72);
        let right_len = rng.random_range(22.0..28.0);
        let left_len = rng.random_range(44.0..52.0);
        let right = push(
            &mut branches,
            Some(trachea),
            1,
            carina,
            carina + right_dir * right_len,
            right_d,
            Vector3::z(),
        );
        let left = push(
            &mut branches,
            Some(trachea),
            1,
            carina,
            carina + left_dir * left_len,
            left_d,
            Vector3::z(),
        );

        let right_lung = lung_points(
            rng,
            Vector3::new(-72.0, 15.0, -55.0),
            Vector3::new(58.0, 75.0, 105.0),
            -22.0,
            options.lung_points,
        );
        let left_lung = lung_points(
            rng,
            Vector3::new(70.0, 18.0, -60.0),
            Vector3::new(52.0, 70.0, 100.0),
            28.0,
            options.lung_points,
        );
        let mut queue = std::collections::VecDeque::from([
            Growing {
                branch: right,
                region: right_lung,
                plane_normal: coronal_normal,
            },
            Growing {
                branch: left,
                region: left_lung,
                plane_normal: coronal_normal,
            },
        ]);
        while let Some(Growing {
            branch,
            region,
            plane_normal,
        }) = queue.pop_front()
        {
            let (end, dir, diameter, generation) = {
                let b = &branches[branch];
                (b.end, b.direction(), 2.0 * b.radius, b.generation)
            };
            if generation >= options.max_generation || region.len() < options.min_region_points {
                continue;
            }
            let centroid =
                region.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / region.len() as f64;
            // The dividing plane contains the branch axis and lies perpendicular to the parent's branching plane.
            let mut divide = plane_normal - dir * dir.dot(&plane_normal);
            if divide.norm() < 1e-6 {
                divide = perpendicular(&dir);
            }
            let divide = divide.normalize();
            let (one, two): (Vec<Point3<f64>>, Vec<Point3<f64>>) = region
                .into_iter()
                .partition(|p| (p.coords - centroid).dot(&divide) >= 0.0);
            if one.is_empty() || two.is_empty() {
                continue;
            }
            let r = one.len() as f64 / (one.len() + two.len()) as f64;
            let children_plane = dir.cross(&divide).normalize();
            for (part, fraction, sign) in [(one, r, 1.0), (two, 1.0 - r, -1.0)] {
                let child_d = diameter * fraction.powf(1.0 / FLOW_EXPONENT);
                if child_d < options.min_diameter {
                    continue;
                }
                let theta = branching_angle(fraction);
                let mut child_dir = dir * theta.cos() + divide * (sign * theta.sin());
                // Kitaoka lets a branch turn towards its region when the rule alone would miss it.
                let part_centroid =
                    part.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / part.len() as f64;
                let to_region = (part_centroid - end.coords).normalize();
                child_dir = (child_dir * 0.75 + to_region * 0.25).normalize();
                let length = (3.0 * child_d * rng.random_range(0.85..1.15))
                    .min((part_centroid - end.coords).norm().max(2.0 * child_d));
                let id = push(
                    &mut branches,
                    Some(branch),
                    generation + 1,
                    end,
                    end + child_dir * length,
                    child_d,
                    children_plane * sign,
                );
                queue.push_back(Growing {
                    branch: id,
                    region: part,
                    plane_normal: children_plane,
                });
            }
        }
        AirwayTree { branches }
    }

    pub fn carina(&self) -> Point3<f64> {
        self.branches[0].end
    }

    /// Branch ends with no children: the phantom's fixed distal ends.
    pub fn distal_ends(&self) -> Vec<Point3<f64>> {
        self.branches
            .iter()
            .filter(|b| b.children.is_empty())
            .map(|b| b.end)
            .collect()
    }

    /// The branches that divide, whose ends are bifurcations.
    pub fn bifurcations(&self) -> impl Iterator<Item = &Branch> {
        self.branches.iter().filter(|b| !b.children.is_empty())
    }

    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::new(f64::MAX, f64::MAX, f64::MAX);
        let mut hi = Point3::new(f64::MIN, f64::MIN, f64::MIN);
        for b in &self.branches {
            let reach = b.radius + b.wall + 2.0 * b.vessel_radius + 2.0;
            for p in [b.start, b.end] {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k] - reach);
                    hi[k] = hi[k].max(p[k] + reach);
                }
            }
        }
        (lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn tree(seed: u64) -> AirwayTree {
        AirwayTree::grow(
            &mut ChaCha8Rng::seed_from_u64(seed),
            &TreeOptions {
                max_generation: 6,
                min_diameter: 2.0,
                lung_points: 4000,
                min_region_points: 20,
            },
        )
    }

    #[test]
    fn the_murray_like_rule_and_the_angles_are_kitaokas() {
        // Symmetric split: both children at acos((1 + 0.5^(4/n) − 0.5^(4/n)) / (2·0.5^(2/n))).
        let theta = branching_angle(0.5);
        let expected = (1.0 / (2.0 * 0.5f64.powf(2.0 / 2.8))).acos();
        assert!((theta - expected).abs() < 1e-12);
        // The child with the larger share turns less.
        assert!(branching_angle(0.8) < branching_angle(0.2));
    }

    #[test]
    fn anatomy_is_realistic() {
        let t = tree(7);
        let trachea = &t.branches[0];
        assert!((105.0..=118.0).contains(&trachea.length()));
        assert!((15.0..=18.0).contains(&(2.0 * trachea.radius)));
        let (right, left) = (&t.branches[1], &t.branches[2]);
        let axis = trachea.direction();
        let angle = |b: &Branch| b.direction().dot(&axis).acos().to_degrees();
        assert!(angle(right) < angle(left), "right steeper");
        assert!(right.radius > left.radius && right.length() < left.length());
        assert!(right.end.x < 0.0 && left.end.x > 0.0, "right is −x in LPS");
        assert!(t.branches.iter().map(|b| b.generation).max().unwrap() >= 5);
        // Children are narrower than parents, and connect to them.
        for b in &t.branches[1..] {
            let p = &t.branches[b.parent.unwrap()];
            assert!(b.radius < p.radius);
            assert_eq!(b.start, p.end);
        }
    }

    #[test]
    fn one_seed_one_tree() {
        let (a, b, c) = (tree(3), tree(3), tree(4));
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
        assert_ne!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&c).unwrap()
        );
    }
}
