//! Which triangle each pixel of a pinhole image sees, found by rasterising the surface index rather than by
//! casting a ray per pixel.
//!
//! Inside a bronchus nearly every ray runs down the lumen past the boxes of the wall around it before it meets the
//! far wall, so a cast opens many boxes for each pixel. The rasteriser instead walks the index's boxes nearest
//! first, drops those outside the view or behind what is already drawn (a depth bound per 8 × 8 tile of pixels,
//! the hierarchical z-buffer of Greene, Kass & Miller 1993), and draws the triangles of the rest with a depth test
//! on 1/z, exact for a plane at every pixel centre. Each pixel's ray then meets the triangle found in double
//! precision (Möller–Trumbore in the camera's frame, its terms linear in the pixel's ray and so set up once per
//! triangle), so depth, normal and light are a cast's wherever a pixel centre does not lie on an edge, and there
//! either triangle is right.
//!
//! Triangles are clipped in the camera's frame to the plane just in front of the lens and to a guard band around
//! the image before they are projected, so that the edge functions stay well conditioned however close the wall
//! comes. A pixel counts as covered up to 10⁻⁹ of a pixel outside an edge, so that two triangles sharing an edge
//! leave no crack between them; the depth test settles the overlap.

use std::ops::Range;

use nalgebra::{Isometry3, Matrix3, Vector3};

use super::surface_index::{Node, SurfaceIndex};
use super::{LensLight, Pinhole};

/// A pixel that sees no triangle within reach.
const NOTHING: u32 = u32::MAX;
const TILE: usize = 8;
/// Surfaces nearer the lens's plane than this (mm) are not drawn; a cast ignores hits nearer than 10⁻⁹ mm.
const NEAR: f64 = 1e-6;
/// The most corners a triangle has once clipped by five planes.
const MAX_CORNERS: usize = 8;

/// The rows of an image every band but the last has: a whole number of tiles, about two bands per thread so
/// that the work-stealing pool can even out the bands that see more.
pub(super) fn band_rows(height: usize) -> usize {
    let bands = 2 * rayon::current_num_threads().max(1);
    height.div_ceil(bands).div_ceil(TILE).max(1) * TILE
}

/// Renders the image rows `rows` of `index` as `shot` sees it, into
/// `out` (those rows of the whole image's buffers), with `corner_normals` the vertex normals of each triangle in
/// the index's order.
pub(super) fn render_band(
    index: &SurfaceIndex,
    corner_normals: &[[Vector3<f64>; 3]],
    shot: &Shot<'_>,
    rows: Range<usize>,
    out: BandOut<'_>,
) {
    let mut seen = vec![NOTHING; rows.len() * shot.camera.width];
    let mut canvas = Canvas::new(shot.camera, shot.camera_to_ct, shot.reach, rows, &mut seen);
    draw(index, &mut canvas);
    canvas.resolve(index, corner_normals, shot.light, out);
}

/// What an image is taken with: the camera, its pose in the mesh's frame, the light and the reach (mm).
pub(super) struct Shot<'a> {
    pub camera: &'a Pinhole,
    pub camera_to_ct: &'a Isometry3<f64>,
    pub light: &'a LensLight,
    pub reach: f64,
}

/// One band's rows of a [`super::Render`]'s buffers.
pub(super) struct BandOut<'a> {
    pub depth: &'a mut [f64],
    pub normal: &'a mut [Vector3<f64>],
    pub shading: &'a mut [f64],
    pub seen: &'a mut [bool],
}

/// Draws the triangles of `index` into the canvas: each pixel's nearest, as its position in the index's order.
fn draw(index: &SurfaceIndex, canvas: &mut Canvas<'_>) {
    if index.nodes.is_empty() || canvas.rows.is_empty() || canvas.width == 0 {
        return;
    }
    let reach = canvas.reach;
    let reach2 = reach * reach;
    let mut stack: Vec<usize> = Vec::with_capacity(128);
    stack.push(0);
    while let Some(n) = stack.pop() {
        let node = &index.nodes[n];
        if !canvas.may_see(node) {
            continue;
        }
        if node.count > 0 {
            let first = node.first_or_right as usize;
            for k in first..first + node.count as usize {
                canvas.draw(&index.corners[k], k as u32);
            }
            continue;
        }
        let (left, right) = (n + 1, node.first_or_right as usize);
        let dl = canvas.distance2(&index.nodes[left]);
        let dr = canvas.distance2(&index.nodes[right]);
        // The nearer child is popped first, so that what it draws can hide the farther one.
        let (near, far) = if dl <= dr {
            ((left, dl), (right, dr))
        } else {
            ((right, dr), (left, dl))
        };
        if far.1 < reach2 {
            stack.push(far.0);
        }
        if near.1 < reach2 {
            stack.push(near.0);
        }
    }
}

/// A clipping plane in the camera's frame: points with `normal · p ≥ offset` are kept.
#[derive(Clone, Copy)]
struct Plane {
    normal: Vector3<f64>,
    offset: f64,
}

impl Plane {
    fn at(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(p) - self.offset
    }
}

struct Canvas<'a> {
    to_camera: Matrix3<f64>,
    origin: Vector3<f64>,
    camera: Pinhole,
    reach: f64,
    rows: Range<usize>,
    width: usize,
    /// The length of each pixel's ray scaled to z = 1.
    ray_length: Vec<f64>,
    /// 1/z of the nearest surface drawn at each pixel of the band; at first that of the reach along its ray.
    inverse_depth: Vec<f64>,
    seen: &'a mut [u32],
    tiles_across: usize,
    /// The least 1/z of each tile's pixels (its farthest), valid where not `stale`.
    tile_least: Vec<f64>,
    stale: Vec<bool>,
    /// The near plane and the guard band's four sides.
    clip: [Plane; 5],
    /// The band's four sides, one pixel out, for boxes that reach behind the lens.
    sides: [Plane; 4],
}

impl<'a> Canvas<'a> {
    /// A canvas for the band `rows`, drawing into `seen`, which comes filled with [`NOTHING`].
    fn new(
        camera: &Pinhole,
        camera_to_ct: &Isometry3<f64>,
        reach: f64,
        rows: Range<usize>,
        seen: &'a mut [u32],
    ) -> Self {
        let width = camera.width;
        let band = rows.len();
        let mut ray_length = Vec::with_capacity(width * band);
        for j in rows.clone() {
            for i in 0..width {
                ray_length.push(camera.ray(i, j).norm());
            }
        }
        let inverse_depth = ray_length.iter().map(|l| l / reach).collect();
        let tiles_across = width.div_ceil(TILE);
        let tiles = tiles_across * band.div_ceil(TILE);
        // Planes x_pixel ≥ a, x_pixel ≤ b (and the same in y) through the lens, as normal · p ≥ 0.
        let at_least_x = |a: f64| Plane {
            normal: Vector3::new(1.0, 0.0, -(a - camera.cx) / camera.fx),
            offset: 0.0,
        };
        let at_most_x = |b: f64| Plane {
            normal: Vector3::new(-1.0, 0.0, (b - camera.cx) / camera.fx),
            offset: 0.0,
        };
        let at_least_y = |a: f64| Plane {
            normal: Vector3::new(0.0, 1.0, -(a - camera.cy) / camera.fy),
            offset: 0.0,
        };
        let at_most_y = |b: f64| Plane {
            normal: Vector3::new(0.0, -1.0, (b - camera.cy) / camera.fy),
            offset: 0.0,
        };
        let guard = width.max(camera.height) as f64;
        let (w, h) = (width as f64, camera.height as f64);
        Self {
            to_camera: camera_to_ct
                .rotation
                .inverse()
                .to_rotation_matrix()
                .into_inner(),
            origin: camera_to_ct.translation.vector,
            camera: *camera,
            reach,
            width,
            ray_length,
            inverse_depth,
            seen,
            tiles_across,
            tile_least: vec![0.0; tiles],
            stale: vec![true; tiles],
            clip: [
                Plane {
                    normal: Vector3::z(),
                    offset: NEAR,
                },
                at_least_x(-guard),
                at_most_x(w - 1.0 + guard),
                at_least_y(-guard),
                at_most_y(h - 1.0 + guard),
            ],
            sides: [
                at_least_x(-1.0),
                at_most_x(w),
                at_least_y(rows.start as f64 - 1.0),
                at_most_y(rows.end as f64),
            ],
            rows,
        }
    }

    /// The squared distance from the lens to a node's box, in the mesh's frame.
    fn distance2(&self, node: &Node) -> f64 {
        (0..3)
            .map(|k| {
                let d = (node.lo[k] - self.origin[k])
                    .max(self.origin[k] - node.hi[k])
                    .max(0.0);
                d * d
            })
            .sum()
    }

    /// Whether anything in a node's box could be seen at a pixel of the band: in front of the lens, inside the
    /// band's view and, where its nearest corner is in front of what is drawn, not hidden.
    fn may_see(&mut self, node: &Node) -> bool {
        let lo = Vector3::from(node.lo) - self.origin;
        let extent = Vector3::from(node.hi) - Vector3::from(node.lo);
        let base = self.to_camera * lo;
        let steps = [
            self.to_camera.column(0) * extent.x,
            self.to_camera.column(1) * extent.y,
            self.to_camera.column(2) * extent.z,
        ];
        let corners: [Vector3<f64>; 8] = std::array::from_fn(|c| {
            let mut p = base;
            for (axis, step) in steps.iter().enumerate() {
                if c & (1 << axis) != 0 {
                    p += step;
                }
            }
            p
        });
        let behind = corners.iter().filter(|p| p.z <= NEAR).count();
        if behind == 8 {
            return false;
        }
        if behind > 0 {
            // Reaching behind the lens: no rectangle to test, only whether it lies wholly off one side.
            return !self
                .sides
                .iter()
                .any(|side| corners.iter().all(|p| side.at(p) < 0.0));
        }
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let mut nearest = f64::INFINITY;
        for p in &corners {
            let (x, y) = self.project(p);
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
            nearest = nearest.min(p.z);
        }
        let Some((i0, i1, j0, j1)) = self.pixels_within(x0, x1, y0, y1) else {
            return false;
        };
        let nearest_inverse = 1.0 / nearest;
        let (t0, t1) = (i0 / TILE, i1 / TILE);
        let (s0, s1) = ((j0 - self.rows.start) / TILE, (j1 - self.rows.start) / TILE);
        for s in s0..=s1 {
            for t in t0..=t1 {
                if self.tile_least(s * self.tiles_across + t) < nearest_inverse {
                    return true;
                }
            }
        }
        false
    }

    fn project(&self, p: &Vector3<f64>) -> (f64, f64) {
        (
            self.camera.fx * p.x / p.z + self.camera.cx,
            self.camera.fy * p.y / p.z + self.camera.cy,
        )
    }

    /// The band's pixel centres inside the rectangle `[x0, x1] × [y0, y1]` (widened by the edges' tolerance), as
    /// inclusive column and row ranges.
    fn pixels_within(
        &self,
        x0: f64,
        x1: f64,
        y0: f64,
        y1: f64,
    ) -> Option<(usize, usize, usize, usize)> {
        let slack = 1e-6;
        let (w, top, bottom) = (
            self.width as f64,
            self.rows.start as f64,
            self.rows.end as f64,
        );
        let i0 = ceil((x0 - slack).clamp(-1.0, w)).max(0.0);
        let i1 = floor((x1 + slack).clamp(-1.0, w)).min(w - 1.0);
        let j0 = ceil((y0 - slack).clamp(top - 1.0, bottom)).max(top);
        let j1 = floor((y1 + slack).clamp(top - 1.0, bottom)).min(bottom - 1.0);
        (i0 <= i1 && j0 <= j1).then_some((i0 as usize, i1 as usize, j0 as usize, j1 as usize))
    }

    /// The farthest surface drawn in a tile, as 1/z, computed again after a draw touched the tile.
    fn tile_least(&mut self, tile: usize) -> f64 {
        if self.stale[tile] {
            let (t, s) = (tile % self.tiles_across, tile / self.tiles_across);
            let band = self.rows.len();
            let mut least = f64::INFINITY;
            for j in s * TILE..((s + 1) * TILE).min(band) {
                let row = &self.inverse_depth[j * self.width..(j + 1) * self.width];
                for &inverse in &row[t * TILE..((t + 1) * TILE).min(self.width)] {
                    least = least.min(inverse);
                }
            }
            self.tile_least[tile] = least;
            self.stale[tile] = false;
        }
        self.tile_least[tile]
    }

    /// Draws one triangle, given as its first corner and two edges in the mesh's frame, as `id`.
    fn draw(&mut self, [a, e1, e2]: &[Vector3<f64>; 3], id: u32) {
        let a = self.to_camera * (a - self.origin);
        let (e1, e2) = (self.to_camera * e1, self.to_camera * e2);
        let normal = e1.cross(&e2);
        let offset = normal.dot(&a);
        // Seen edge on, or degenerate: a cast meets it nowhere either.
        if offset.abs() <= 1e-12 * normal.norm() || normal.norm() == 0.0 {
            return;
        }
        let mut corners = [Vector3::zeros(); MAX_CORNERS];
        corners[..3].copy_from_slice(&[a, a + e1, a + e2]);
        let mut count = 3;
        for plane in &self.clip {
            count = clip(&mut corners, count, plane);
            if count < 3 {
                return;
            }
        }
        let mut screen = [(0.0, 0.0); MAX_CORNERS];
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for (s, p) in screen.iter_mut().zip(&corners[..count]) {
            *s = self.project(p);
            x0 = x0.min(s.0);
            x1 = x1.max(s.0);
            y0 = y0.min(s.1);
            y1 = y1.max(s.1);
        }
        let Some((i0, i1, j0, j1)) = self.pixels_within(x0, x1, y0, y1) else {
            return;
        };
        let screen = &screen[..count];
        let twice_area: f64 = (0..count)
            .map(|k| {
                let (p, q) = (screen[k], screen[(k + 1) % count]);
                p.0 * q.1 - q.0 * p.1
            })
            .sum();
        if twice_area == 0.0 {
            return;
        }
        let sign = twice_area.signum();
        // Each edge as e(x, y) = ex·x + ey·y + e0, positive inside, with its tolerance.
        let mut edges = [(0.0, 0.0, 0.0, 0.0); MAX_CORNERS];
        for (k, edge) in edges.iter_mut().enumerate().take(count) {
            let (p, q) = (screen[k], screen[(k + 1) % count]);
            let ex = -(q.1 - p.1) * sign;
            let ey = (q.0 - p.0) * sign;
            *edge = (
                ex,
                ey,
                -(ex * p.0 + ey * p.1),
                -1e-9 * (ex * ex + ey * ey).sqrt(),
            );
        }
        let edges = &edges[..count];
        // 1/z on the triangle's plane n · p = d along the ray through pixel (x, y): (n · ray(x, y)) / d.
        let (fx, fy, cx, cy) = (
            self.camera.fx,
            self.camera.fy,
            self.camera.cx,
            self.camera.cy,
        );
        let dx = normal.x / (fx * offset);
        let dy = normal.y / (fy * offset);
        let d0 = (normal.z - normal.x * cx / fx - normal.y * cy / fy) / offset;
        let mut drew = false;
        let mut values = [0.0; MAX_CORNERS];
        for j in j0..=j1 {
            let (x, y) = (i0 as f64, j as f64);
            for (value, &(ex, ey, e0, _)) in values.iter_mut().zip(edges) {
                *value = ex * x + ey * y + e0;
            }
            let mut inverse = dx * x + dy * y + d0;
            let row = (j - self.rows.start) * self.width;
            for i in i0..=i1 {
                let p = row + i;
                if inverse > self.inverse_depth[p]
                    && values
                        .iter()
                        .zip(edges)
                        .all(|(value, &(_, _, _, tolerance))| *value >= tolerance)
                {
                    self.inverse_depth[p] = inverse;
                    self.seen[p] = id;
                    drew = true;
                }
                for (value, &(ex, ..)) in values.iter_mut().zip(edges) {
                    *value += ex;
                }
                inverse += dx;
            }
        }
        if drew {
            let (s0, s1) = ((j0 - self.rows.start) / TILE, (j1 - self.rows.start) / TILE);
            for s in s0..=s1 {
                for t in i0 / TILE..=i1 / TILE {
                    self.stale[s * self.tiles_across + t] = true;
                }
            }
        }
    }
}

impl Canvas<'_> {
    /// Each drawn pixel's ray met with its triangle: depth, the normal facing the camera and the light.
    fn resolve(
        &self,
        index: &SurfaceIndex,
        corner_normals: &[[Vector3<f64>; 3]],
        light: &LensLight,
        out: BandOut<'_>,
    ) {
        let mut triangle = None;
        let mut terms = Terms::default();
        for (p, &k) in self.seen.iter().enumerate() {
            if k == NOTHING {
                continue;
            }
            if triangle != Some(k) {
                terms = Terms::new(
                    self,
                    &index.corners[k as usize],
                    &corner_normals[k as usize],
                );
                triangle = Some(k);
            }
            let (i, j) = (p % self.width, self.rows.start + p / self.width);
            let ray = Vector3::new(
                (i as f64 - self.camera.cx) / self.camera.fx,
                (j as f64 - self.camera.cy) / self.camera.fy,
                1.0,
            );
            let det = terms.det.dot(&ray);
            if det == 0.0 {
                continue;
            }
            let inverse = 1.0 / det;
            let u = (terms.u.dot(&ray) * inverse).clamp(0.0, 1.0);
            let v = (terms.v.dot(&ray) * inverse).clamp(0.0, 1.0 - u);
            let depth = terms.depth * inverse;
            let interpolated =
                terms.normals[0] * (1.0 - u - v) + terms.normals[1] * u + terms.normals[2] * v;
            let mut facing = interpolated.try_normalize(1e-15).unwrap_or(terms.flat);
            if facing.dot(&ray) > 0.0 {
                facing = -facing;
            }
            let length = self.ray_length[p];
            let distance = depth * length;
            out.depth[p] = depth;
            out.normal[p] = facing;
            out.shading[p] = light.radiance(-facing.dot(&ray) / length, distance);
            out.seen[p] = true;
        }
    }
}

/// Möller–Trumbore for rays from the lens along `ray = (x, y, 1)` in the camera's frame, against one triangle
/// (corner A, edges E1, E2 there): det = ray · (E2 × E1), u·det = ray · (A × E2), v·det = ray · (E1 × A) and
/// depth·det = E2 · (E1 × A), so per pixel three dot products and one division.
#[derive(Default)]
struct Terms {
    det: Vector3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
    depth: f64,
    /// The corners' vertex normals and the face's, in the camera's frame.
    normals: [Vector3<f64>; 3],
    flat: Vector3<f64>,
}

impl Terms {
    fn new(
        canvas: &Canvas<'_>,
        [a, e1, e2]: &[Vector3<f64>; 3],
        normals: &[Vector3<f64>; 3],
    ) -> Self {
        let m = &canvas.to_camera;
        let a = m * (a - canvas.origin);
        let (e1, e2) = (m * e1, m * e2);
        let e1_a = e1.cross(&a);
        Self {
            det: e2.cross(&e1),
            u: a.cross(&e2),
            v: e1_a,
            depth: e2.dot(&e1_a),
            normals: normals.map(|n| m * n),
            flat: e1
                .cross(&e2)
                .try_normalize(1e-300)
                .unwrap_or_else(Vector3::z),
        }
    }
}

/// `f64::floor` and `ceil` for values within the range of `i64`, by truncation: without SSE 4.1 (which a
/// portable x86-64 build may not assume) they are library calls, four per triangle and per box.
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

fn ceil(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t < x {
        t + 1.0
    } else {
        t
    }
}

/// Sutherland–Hodgman: the convex polygon `corners[..count]` cut to `plane`'s kept side, in place; its new count.
fn clip(corners: &mut [Vector3<f64>; MAX_CORNERS], count: usize, plane: &Plane) -> usize {
    let values: [f64; MAX_CORNERS] = std::array::from_fn(|k| {
        if k < count {
            plane.at(&corners[k])
        } else {
            0.0
        }
    });
    if values[..count].iter().all(|&v| v >= 0.0) {
        return count;
    }
    let mut out = [Vector3::zeros(); MAX_CORNERS];
    let mut n = 0;
    for k in 0..count {
        let next = (k + 1) % count;
        let (p, q) = (corners[k], corners[next]);
        let (vp, vq) = (values[k], values[next]);
        if vp >= 0.0 && n < MAX_CORNERS {
            out[n] = p;
            n += 1;
        }
        if (vp >= 0.0) != (vq >= 0.0) && n < MAX_CORNERS {
            out[n] = p + (q - p) * (vp / (vp - vq));
            n += 1;
        }
    }
    *corners = out;
    n
}
