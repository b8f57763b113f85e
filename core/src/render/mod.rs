//! Virtual bronchoscopy: the airway mesh seen from a camera pose, as the image registration compares it with the
//! video. Per pixel of an undistorted pinhole image: the depth along the view axis, the surface normal in the
//! camera frame (facing the camera), and the shading a point light at the lens gives (Lambertian, 1/r² falloff),
//! with a mask of the pixels whose ray meets no surface within reach.
//!
//! A pinhole image is rasterised ([`visibility`]): the [`SurfaceIndex`]'s boxes nearest first, culled against the
//! view and what is already drawn, bands of rows in parallel on the caller's pool; each pixel then meets the
//! triangle it sees along its own ray, in double precision. Other lenses cast a ray per pixel through the same
//! index. Normals are the mesh's vertex normals interpolated across each triangle, so a smoothed airway shades
//! smoothly rather than facet by facet.

mod reprojection;
pub mod surface_index;
mod visibility;

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

pub use reprojection::SurfacePoints;
pub use surface_index::{Hit, SurfaceIndex};

use crate::camera::CameraCalibration;
use crate::mesh::TriangleMesh;

/// An undistorted pinhole camera (OpenCV frame: x right, y down, z along the view), pixel centres at integers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// A `width` × `height` image with square pixels of focal length `f`, its principal point at the centre.
    pub fn centred(width: usize, height: usize, f: f64) -> Self {
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        }
    }

    /// The calibrated camera's intrinsics (its lens distortion left out) for an image of `width` × `height`, the
    /// focal lengths and principal point scaled from the calibration's image size.
    pub fn of_calibration(calibration: &CameraCalibration, width: usize, height: usize) -> Self {
        let sx = width as f64 / f64::from(calibration.image_size[0].max(1));
        let sy = height as f64 / f64::from(calibration.image_size[1].max(1));
        Self {
            width,
            height,
            fx: calibration.fx * sx,
            fy: calibration.fy * sy,
            cx: (calibration.cx + 0.5) * sx - 0.5,
            cy: (calibration.cy + 0.5) * sy - 0.5,
        }
    }

    /// The ray through pixel `(i, j)` in the camera frame, scaled to z = 1.
    pub fn ray(&self, i: usize, j: usize) -> Vector3<f64> {
        Vector3::new(
            (i as f64 - self.cx) / self.fx,
            (j as f64 - self.cy) / self.fy,
            1.0,
        )
    }
}

/// Where each pixel of an image looks: a unit direction in the camera frame, or none (outside a wide lens's image
/// circle).
pub trait PixelRays: Sync {
    fn size(&self) -> (usize, usize);
    fn ray(&self, i: usize, j: usize) -> Option<Vector3<f64>>;
    /// The pinhole these rays are, if they are one's: its images are rasterised rather than cast.
    fn pinhole(&self) -> Option<&Pinhole> {
        None
    }
}

impl PixelRays for Pinhole {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    fn ray(&self, i: usize, j: usize) -> Option<Vector3<f64>> {
        Some(Pinhole::ray(self, i, j).normalize())
    }
    fn pinhole(&self) -> Option<&Pinhole> {
        Some(self)
    }
}

/// Any camera's rays, cast one by one even for a pinhole: the reference the rasteriser is held to.
pub struct CastRays<'a, C: PixelRays>(pub &'a C);

impl<C: PixelRays> PixelRays for CastRays<'_, C> {
    fn size(&self) -> (usize, usize) {
        self.0.size()
    }
    fn ray(&self, i: usize, j: usize) -> Option<Vector3<f64>> {
        self.0.ray(i, j)
    }
}

/// The calibrated lens itself, distortion included: each pixel's ray through the calibration's undistortion, for
/// renders that overlay the video (the registration works on undistorted [`Pinhole`] images).
#[derive(Debug, Clone)]
pub struct LensRays {
    width: usize,
    height: usize,
    rays: Vec<Option<Vector3<f64>>>,
}

impl LensRays {
    /// The lens's rays for an image of `width` × `height` (the calibration's pixels scaled to it), pixel centres
    /// at integer coordinates as OpenCV has them.
    pub fn new(calibration: &CameraCalibration, width: usize, height: usize) -> Self {
        let sx = f64::from(calibration.image_size[0].max(1)) / width.max(1) as f64;
        let sy = f64::from(calibration.image_size[1].max(1)) / height.max(1) as f64;
        let rays = (0..width * height)
            .map(|n| {
                let (i, j) = (n % width, n / width);
                let pixel =
                    nalgebra::Point2::new((i as f64 + 0.5) * sx - 0.5, (j as f64 + 0.5) * sy - 0.5);
                calibration
                    .normalise(pixel)
                    .map(|x| Vector3::new(x.x, x.y, 1.0).normalize())
            })
            .collect();
        Self {
            width,
            height,
            rays,
        }
    }
}

impl PixelRays for LensRays {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    fn ray(&self, i: usize, j: usize) -> Option<Vector3<f64>> {
        self.rays[j * self.width + i]
    }
}

/// A point light at the lens: the radiance of a surface at distance r along the ray, facing the light at angle
/// θ, is `power · cos θ / r²`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensLight {
    pub power: f64,
}

impl LensLight {
    /// The radiance of a surface `distance` mm along the ray whose normal makes `cosine` with the way back to the
    /// lens (none where it faces away).
    pub fn radiance(&self, cosine: f64, distance: f64) -> f64 {
        self.power * cosine.max(0.0) / (distance * distance)
    }
}

impl Default for LensLight {
    /// Full brightness for a wall 10 mm away that faces the lens.
    fn default() -> Self {
        Self { power: 100.0 }
    }
}

/// What a render gives, row-major. Pixels whose ray meets nothing within reach have `seen` false, depth
/// infinite, a zero normal and no light.
#[derive(Debug, Clone, PartialEq)]
pub struct Render {
    pub width: usize,
    pub height: usize,
    /// Depth along the camera's z axis, mm.
    pub depth: Vec<f64>,
    /// Unit surface normal in the camera frame, facing the camera.
    pub normal: Vec<Vector3<f64>>,
    pub shading: Vec<f64>,
    pub seen: Vec<bool>,
}

/// A mesh ready to be rendered: the mesh, its index and the vertex normals at each triangle's corners, kept in
/// step when the mesh deforms.
#[derive(Debug, Clone)]
pub struct RenderScene {
    mesh: TriangleMesh,
    index: SurfaceIndex,
    /// In the index's order: each triangle's three vertex normals. Stored per triangle (not per vertex) beside
    /// the index's corners, because a render reads them for every pixel and a gather through the vertex numbers
    /// costs a cache miss per corner.
    corner_normals: Vec<[Vector3<f64>; 3]>,
}

/// Fills `out` (in place, so that a deformation allocates nothing) with each triangle's vertex normals, in the
/// index's order.
fn corner_normals(mesh: &TriangleMesh, index: &SurfaceIndex, out: &mut Vec<[Vector3<f64>; 3]>) {
    let normals = mesh.vertex_normals();
    out.resize(index.order.len(), [Vector3::zeros(); 3]);
    for (corners, &t) in out.iter_mut().zip(&index.order) {
        *corners = mesh.triangles[t as usize].map(|v| normals[v as usize]);
    }
}

impl RenderScene {
    pub fn new(mesh: TriangleMesh) -> Self {
        let index = SurfaceIndex::build(&mesh);
        let mut normals = Vec::new();
        corner_normals(&mesh, &index, &mut normals);
        Self {
            mesh,
            index,
            corner_normals: normals,
        }
    }

    pub fn mesh(&self) -> &TriangleMesh {
        &self.mesh
    }

    /// Moves the vertices to `positions` (the same mesh deformed, e.g. to a new b), refitting the index rather
    /// than rebuilding it. Positions of another length are refused.
    pub fn deform(&mut self, positions: &[Point3<f64>]) -> Result<(), RenderError> {
        if positions.len() != self.mesh.vertices.len() {
            return Err(RenderError::VertexCount {
                expected: self.mesh.vertices.len(),
                got: positions.len(),
            });
        }
        self.deform_with(|vertices| vertices.copy_from_slice(positions));
        Ok(())
    }

    /// Moves the vertices in place by `write` (given every vertex, to overwrite), then refits the index: the
    /// deformation of [`Self::deform`] without a buffer of positions between the model and the scene.
    pub fn deform_with(&mut self, write: impl FnOnce(&mut [Point3<f64>])) {
        write(&mut self.mesh.vertices);
        self.index.refit(&self.mesh);
        corner_normals(&self.mesh, &self.index, &mut self.corner_normals);
    }

    /// The nearest surface along a ray from `origin` in direction `direction` (any length), within `reach` mm.
    pub fn cast(&self, origin: &Point3<f64>, direction: &Vector3<f64>, reach: f64) -> Option<Hit> {
        let unit = direction.try_normalize(1e-15)?;
        self.index.cast(origin, &unit, reach)
    }

    /// The normal at a hit, interpolated from the vertex normals, in the mesh's frame (pointing out of the solid).
    pub fn normal_at(&self, hit: &Hit) -> Vector3<f64> {
        let [a, b, c] = self.corner_normals[hit.slot];
        let n = a * (1.0 - hit.u - hit.v) + b * hit.u + c * hit.v;
        n.try_normalize(1e-15)
            .unwrap_or_else(|| self.mesh.triangle_normal(hit.triangle))
    }

    /// Renders the scene through `camera` (a [`Pinhole`], or the calibrated lens's [`LensRays`]) from
    /// `camera_to_ct` (the camera's pose in the mesh's frame, CT LPS mm), seeing no further than `reach` mm.
    pub fn render(
        &self,
        camera: &impl PixelRays,
        camera_to_ct: &Isometry3<f64>,
        light: &LensLight,
        reach: f64,
    ) -> Render {
        let (width, height) = camera.size();
        let n = width * height;
        let mut out = Render {
            width,
            height,
            depth: vec![f64::INFINITY; n],
            normal: vec![Vector3::zeros(); n],
            shading: vec![0.0; n],
            seen: vec![false; n],
        };
        if let Some(pinhole) = camera.pinhole() {
            let rows = visibility::band_rows(height);
            let chunk = (rows * width).max(1);
            out.depth
                .par_chunks_mut(chunk)
                .zip(out.normal.par_chunks_mut(chunk))
                .zip(out.shading.par_chunks_mut(chunk))
                .zip(out.seen.par_chunks_mut(chunk))
                .enumerate()
                .for_each(|(band, (((depth, normal), shading), seen))| {
                    let first = band * rows;
                    let count = depth.len() / width.max(1);
                    visibility::render_band(
                        &self.index,
                        &self.corner_normals,
                        &visibility::Shot {
                            camera: pinhole,
                            camera_to_ct,
                            light,
                            reach,
                        },
                        first..first + count,
                        visibility::BandOut {
                            depth,
                            normal,
                            shading,
                            seen,
                        },
                    );
                });
            return out;
        }
        let origin = Point3::from(camera_to_ct.translation.vector);
        let rotation = camera_to_ct.rotation;
        let to_camera = rotation.inverse();
        out.depth
            .par_chunks_mut(width.max(1))
            .zip(out.normal.par_chunks_mut(width.max(1)))
            .zip(out.shading.par_chunks_mut(width.max(1)))
            .zip(out.seen.par_chunks_mut(width.max(1)))
            .enumerate()
            .for_each(|(j, (((depth, normal), shading), seen))| {
                for i in 0..width {
                    let Some(unit) = camera.ray(i, j) else {
                        continue;
                    };
                    let Some(hit) = self.index.cast(&origin, &(rotation * unit), reach) else {
                        continue;
                    };
                    // The side facing the camera, in the camera's frame.
                    let mut facing = to_camera * self.normal_at(&hit);
                    if facing.dot(&unit) > 0.0 {
                        facing = -facing;
                    }
                    depth[i] = hit.distance * unit.z;
                    normal[i] = facing;
                    shading[i] = light.radiance(-facing.dot(&unit), hit.distance);
                    seen[i] = true;
                }
            });
        out
    }
}

impl Render {
    /// The surface gradients of pq-space, `p = −n_x / n_z`, `q = −n_y / n_z`, from the normals; `None` where no
    /// surface is seen or it is seen edge on.
    pub fn pq(&self) -> Vec<Option<(f64, f64)>> {
        self.normal
            .iter()
            .zip(&self.seen)
            .map(|(n, &seen)| (seen && n.z.abs() > 1e-6).then(|| (-n.x / n.z, -n.y / n.z)))
            .collect()
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RenderError {
    #[error("the deformed mesh has {got} vertices, the scene's {expected}")]
    VertexCount { expected: usize, got: usize },
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A tube of radius `r` along z from 0 to `length`, `segments` around, its normals pointing out.
    pub(super) fn tube(r: f64, length: f64, segments: usize, rings: usize) -> TriangleMesh {
        let mut mesh = TriangleMesh::default();
        for k in 0..=rings {
            for s in 0..segments {
                let a = 2.0 * std::f64::consts::PI * s as f64 / segments as f64;
                mesh.vertices.push(Point3::new(
                    r * a.cos(),
                    r * a.sin(),
                    length * k as f64 / rings as f64,
                ));
            }
        }
        for k in 0..rings {
            for s in 0..segments {
                let at = |k: usize, s: usize| (k * segments + s % segments) as u32;
                mesh.triangles
                    .push([at(k, s), at(k, s + 1), at(k + 1, s + 1)]);
                mesh.triangles
                    .push([at(k, s), at(k + 1, s + 1), at(k + 1, s)]);
            }
        }
        mesh
    }

    #[test]
    fn a_cylinder_seen_along_its_axis_gives_the_analytic_depth_normal_and_light() {
        let (r, length) = (8.0, 400.0);
        let scene = RenderScene::new(tube(r, length, 2048, 40));
        let camera = Pinhole::centred(64, 48, 40.0);
        // On the axis, looking down it: the camera's z is the tube's z.
        let pose =
            Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::identity());
        let light = LensLight::default();
        let render = scene.render(&camera, &pose, &light, 1000.0);
        let mut compared = 0;
        for j in 0..camera.height {
            for i in 0..camera.width {
                let n = j * camera.width + i;
                let ray = camera.ray(i, j);
                let radial = ray.x.hypot(ray.y);
                // The wall at depth r / radial, if that is inside the tube.
                let expected = r / radial;
                if expected + 1.0 > length - 1.0 {
                    continue;
                }
                assert!(render.seen[n]);
                assert!(
                    (render.depth[n] - expected).abs() < 0.01,
                    "pixel ({i}, {j}): depth {} for {expected}",
                    render.depth[n]
                );
                let inward = Vector3::new(-ray.x, -ray.y, 0.0) / radial;
                assert!(
                    (render.normal[n] - inward).norm() < 1e-3,
                    "{:?}",
                    render.normal[n]
                );
                let distance = expected * ray.norm();
                let cos = radial / ray.norm();
                let want = light.power * cos / (distance * distance);
                assert!(
                    (render.shading[n] - want).abs() < 1e-3 * want,
                    "{} {want}",
                    render.shading[n]
                );
                compared += 1;
            }
        }
        assert!(compared > 2500, "{compared}");
        // Looking out of the open end: nothing within reach.
        let out = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 399.0),
            UnitQuaternion::identity(),
        );
        let centre = scene.render(&camera, &out, &light, 1000.0);
        assert!(!centre.seen[24 * 64 + 32] && centre.depth[24 * 64 + 32].is_infinite());
    }

    #[test]
    fn a_rasterised_pinhole_sees_what_casting_its_rays_sees() {
        // A bent, squashed tube: from inside it, near its wall, outside it and across its open end.
        let mesh = tube(6.0, 80.0, 96, 40);
        let bent: Vec<Point3<f64>> = mesh
            .vertices
            .iter()
            .map(|p| Point3::new(p.x + 0.003 * p.z * p.z, p.y * 0.8, p.z))
            .collect();
        let mut scene = RenderScene::new(mesh);
        scene.deform(&bent).unwrap();
        let poses = [
            ((0.0, 0.0, 3.0), (0.0, 0.0, 0.0)),
            ((1.0, -0.5, 20.0), (0.1, -0.2, 0.7)),
            // 0.05 mm from the wall, looking across the tube and along it.
            ((5.95, 0.0, 30.0), (0.0, -1.2, 0.0)),
            ((5.95, 0.0, 30.0), (0.0, 0.3, 2.0)),
            // Outside, looking at the tube's side; beyond its open end, looking back in.
            ((40.0, 3.0, 40.0), (0.0, -1.5, 0.0)),
            ((2.0, 1.0, 95.0), (3.1, 0.05, 0.0)),
        ];
        let cameras = [
            Pinhole::centred(64, 48, 30.0),
            Pinhole::centred(37, 29, 12.0),
            Pinhole {
                width: 50,
                height: 21,
                fx: 40.0,
                fy: 35.0,
                cx: 20.3,
                cy: 12.9,
            },
        ];
        let (mut compared, mut seams) = (0, 0);
        for &((x, y, z), (roll, pitch, yaw)) in &poses {
            let pose = Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            );
            for camera in &cameras {
                for reach in [500.0, 25.0] {
                    let light = LensLight::default();
                    let drawn = scene.render(camera, &pose, &light, reach);
                    let cast = scene.render(&CastRays(camera), &pose, &light, reach);
                    for n in 0..drawn.depth.len() {
                        if !cast.seen[n] {
                            // A ray run exactly along an edge two triangles share can slip between them
                            // when cast; rasterised, the edge is covered.
                            seams += usize::from(drawn.seen[n]);
                            continue;
                        }
                        assert!(
                            drawn.seen[n]
                                && (drawn.depth[n] - cast.depth[n]).abs() < 1e-9
                                && (drawn.normal[n] - cast.normal[n]).norm() < 1e-9
                                && (drawn.shading[n] - cast.shading[n]).abs() < 1e-9,
                            "pose {x} {y} {z}, reach {reach}, pixel {n}: {} against {}",
                            drawn.depth[n],
                            cast.depth[n]
                        );
                        compared += 1;
                    }
                }
            }
        }
        assert!(compared > 20_000, "{compared}");
        // Only the rows of the 29-row camera whose rays lie in the tube's seam plane y = 0 (its centre row when
        // the camera sits at y = 0 and turns about y): a few dozen pixels.
        eprintln!("{compared} pixels agree; {seams} seen only rasterised");
        assert!(seams < 200, "{seams}");
    }

    #[test]
    fn a_deformed_scene_renders_as_one_built_on_the_deformed_mesh() {
        let mesh = tube(6.0, 80.0, 64, 16);
        let bent: Vec<Point3<f64>> = mesh
            .vertices
            .iter()
            .map(|p| Point3::new(p.x + 0.002 * p.z * p.z, p.y * 0.9, p.z))
            .collect();
        let mut refitted = RenderScene::new(mesh.clone());
        refitted.deform(&bent).unwrap();
        let mut rebuilt_mesh = mesh;
        rebuilt_mesh.vertices = bent;
        let rebuilt = RenderScene::new(rebuilt_mesh);
        let camera = Pinhole::centred(32, 32, 20.0);
        let pose = Isometry3::from_parts(
            Translation3::new(0.5, -0.3, 5.0),
            UnitQuaternion::from_euler_angles(0.05, -0.1, 0.3),
        );
        let a = refitted.render(&camera, &pose, &LensLight::default(), 500.0);
        let b = rebuilt.render(&camera, &pose, &LensLight::default(), 500.0);
        assert_eq!(a.seen, b.seen);
        for n in 0..a.depth.len() {
            if a.seen[n] {
                assert!((a.depth[n] - b.depth[n]).abs() < 1e-9);
            }
        }
        assert!(a.seen.iter().filter(|&&s| s).count() > 900);
        assert_eq!(
            refitted.deform(&[Point3::origin()]),
            Err(RenderError::VertexCount {
                expected: 64 * 17,
                got: 1
            })
        );
    }

    #[test]
    fn the_phantom_trachea_meshed_finely_is_seen_where_the_phantom_renderer_sees_it() {
        use crate::phantom::{
            self, airway_geometry::AirwayGeometry, bronchoscope_render, Preset, Spec,
        };
        let spec = Spec::of(Preset::Demo);
        let tree = phantom::airway_tree(3, &spec);
        let geometry = AirwayGeometry::at(&tree, &phantom::breathing_field(&tree), 0.0);
        let trachea = &tree.branches[0];
        let axis = (trachea.end - trachea.start).normalize();
        let eye = trachea.start + axis * 15.0;
        // The lumen's signed distance on a 0.25 mm grid over a box around the camera, meshed at 0.
        let lo = eye - Vector3::repeat(14.0);
        let mesh = geometry.wall_mesh_near(&eye, 14.0, 0.25);
        let scene = RenderScene::new(mesh);
        let camera = Pinhole::centred(48, 48, 24.0);
        // The camera looks along the trachea, its x axis anywhere across.
        let across = axis.cross(&Vector3::x()).normalize();
        let rotation =
            nalgebra::Rotation3::from_basis_unchecked(&[across.cross(&axis), across, axis]);
        let pose = Isometry3::from_parts(
            Translation3::from(eye.coords),
            UnitQuaternion::from_rotation_matrix(&rotation),
        );
        let render = scene.render(&camera, &pose, &LensLight::default(), 100.0);
        let candidates = bronchoscope_render::visible_capsules(&geometry, &eye);
        let inside_box =
            |p: &Point3<f64>| (0..3).all(|a| p[a] > lo[a] + 1.0 && p[a] < lo[a] + 27.0);
        let mut errors = Vec::new();
        for j in 0..camera.height {
            for i in 0..camera.width {
                let ray = camera.ray(i, j);
                let direction = rotation * ray.normalize();
                let Some((t, _)) =
                    bronchoscope_render::exit(&geometry, &candidates, &eye, &direction)
                else {
                    continue;
                };
                if !inside_box(&(eye + direction * t)) {
                    continue;
                }
                let n = j * camera.width + i;
                assert!(render.seen[n], "pixel ({i}, {j}) sees no wall at {t:.2} mm");
                errors.push((render.depth[n] * ray.norm() - t).abs());
            }
        }
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        let p95 = errors[errors.len() * 95 / 100];
        eprintln!(
            "{} pixels: median {median:.4} mm, 95th percentile {p95:.4} mm, worst {:.4} mm",
            errors.len(),
            errors[errors.len() - 1]
        );
        assert!(errors.len() > 1000, "{} pixels compared", errors.len());
        // Measured: median 0.0012 mm, 95th percentile 0.0021 mm, worst 0.0031 mm (the mesh is linear between the
        // 0.25 mm samples of the distance).
        assert!(
            median < 0.0025 && p95 < 0.005,
            "median {median:.4} mm, 95th percentile {p95:.4} mm"
        );
        assert!(errors[errors.len() - 1] < 0.01);
    }

    #[test]
    fn a_tilted_plane_gives_its_gradients_in_pq_space() {
        // The plane z = 10 + 0.3 x − 0.2 y in the camera's frame, as two large triangles.
        let z = |x: f64, y: f64| 10.0 + 0.3 * x - 0.2 * y;
        let corners = [(-50.0, -50.0), (50.0, -50.0), (50.0, 50.0), (-50.0, 50.0)];
        let mesh = TriangleMesh {
            vertices: corners
                .iter()
                .map(|&(x, y)| Point3::new(x, y, z(x, y)))
                .collect(),
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        };
        let camera = Pinhole::centred(16, 12, 10.0);
        let render = RenderScene::new(mesh).render(
            &camera,
            &Isometry3::identity(),
            &LensLight::default(),
            100.0,
        );
        for (n, pq) in render.pq().iter().enumerate() {
            let (p, q) = pq.expect("every pixel sees the plane");
            assert!(
                (p - 0.3).abs() < 1e-9 && (q + 0.2).abs() < 1e-9,
                "pixel {n}: {p} {q}"
            );
            // The depth is the plane's z where the pixel's ray meets it.
            let ray = camera.ray(n % 16, n / 16);
            let t = 10.0 / (1.0 - 0.3 * ray.x + 0.2 * ray.y);
            assert!((render.depth[n] - t).abs() < 1e-9);
        }
    }

    #[test]
    fn the_lens_rays_of_a_lens_without_distortion_are_the_pinholes() {
        let calibration = CameraCalibration::pinhole([640, 480], [300.0, 310.0], [319.5, 239.5]);
        let pinhole = Pinhole::of_calibration(&calibration, 160, 120);
        let lens = LensRays::new(&calibration, 160, 120);
        for (i, j) in [(0, 0), (80, 60), (159, 119), (17, 93)] {
            let a = PixelRays::ray(&pinhole, i, j).unwrap();
            let b = lens.ray(i, j).unwrap();
            assert!((a - b).norm() < 1e-9, "({i}, {j}): {a:?} {b:?}");
        }
        // A strong fisheye bends the corner rays further out than the pinhole's.
        let fisheye = CameraCalibration {
            lens: crate::camera::LensModel::Fisheye {
                k: [0.3, 0.0, 0.0, 0.0],
            },
            ..calibration
        };
        let bent = LensRays::new(&fisheye, 160, 120).ray(0, 0).unwrap();
        let straight = PixelRays::ray(&pinhole, 0, 0).unwrap();
        assert!(bent.z < straight.z, "{bent:?} {straight:?}");
    }
}
