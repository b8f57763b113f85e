//! Slices of a volume for display, in the radiological convention: axial and coronal views show the patient's
//! right on the left of the image; axial has anterior at the top, coronal and sagittal have superior at the
//! top, sagittal has anterior on the left. Pixels are resampled to squares of the finer of the two spacings.

use nalgebra::Vector3;

use super::CtVolume;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plane {
    Axial,
    Coronal,
    Sagittal,
}

impl Plane {
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "axial" => Some(Self::Axial),
            "coronal" => Some(Self::Coronal),
            "sagittal" => Some(Self::Sagittal),
            _ => None,
        }
    }

    /// (image x direction, image y direction, plane normal) in LPS.
    fn axes(self) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        match self {
            Self::Axial => (Vector3::x(), Vector3::y(), Vector3::z()),
            Self::Coronal => (Vector3::x(), -Vector3::z(), Vector3::y()),
            Self::Sagittal => (Vector3::y(), -Vector3::z(), Vector3::x()),
        }
    }
}

/// A display slice: `width × height` values, row by row from the top, and the side of a pixel in mm.
#[derive(Debug, Clone, PartialEq)]
pub struct DisplaySlice {
    pub width: usize,
    pub height: usize,
    pub pixel_mm: f64,
    pub values: Vec<f32>,
    /// Which voxel index along the volume axis nearest the plane normal this is, and how many there are.
    pub index: usize,
    pub count: usize,
}

/// Which voxel axis runs along a patient direction, and whether it runs with (+1) or against (−1) it.
fn voxel_axis_along(volume: &CtVolume, direction: Vector3<f64>) -> (usize, f64) {
    let d = volume.direction();
    (0..3)
        .map(|axis| (axis, d.column(axis).dot(&direction)))
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .map(|(axis, cos)| (axis, cos.signum()))
        .unwrap_or((0, 1.0))
}

/// How many slices a plane has (along the voxel axis nearest its normal).
pub fn slice_count(volume: &CtVolume, plane: Plane) -> usize {
    let (_, _, normal) = plane.axes();
    volume.dims()[voxel_axis_along(volume, normal).0]
}

/// The slice at voxel index `index` along the axis nearest the plane's normal (clamped to the volume),
/// sampled bilinearly within that voxel plane.
pub fn display_slice(volume: &CtVolume, plane: Plane, index: usize) -> DisplaySlice {
    let (x_dir, y_dir, normal) = plane.axes();
    let (n_axis, _) = voxel_axis_along(volume, normal);
    let (u_axis, u_sign) = voxel_axis_along(volume, x_dir);
    let (v_axis, v_sign) = voxel_axis_along(volume, y_dir);
    let dims = volume.dims();
    let spacing = volume.spacing();
    let count = dims[n_axis];
    let index = index.min(count - 1);
    let pixel_mm = spacing[u_axis].min(spacing[v_axis]);
    let extent_u = (dims[u_axis] - 1) as f64 * spacing[u_axis];
    let extent_v = (dims[v_axis] - 1) as f64 * spacing[v_axis];
    let width = (extent_u / pixel_mm).round() as usize + 1;
    let height = (extent_v / pixel_mm).round() as usize + 1;
    let sample = |u: f64, v: f64| -> f32 {
        // (u, v): continuous voxel coordinates along the u and v axes, already flipped to the display's sense.
        let lo = |x: f64, n: usize| (x.floor().max(0.0) as usize).min(n - 1);
        let (u0, v0) = (lo(u, dims[u_axis]), lo(v, dims[v_axis]));
        let (u1, v1) = (
            (u0 + 1).min(dims[u_axis] - 1),
            (v0 + 1).min(dims[v_axis] - 1),
        );
        let (fu, fv) = (
            (u - u0 as f64).clamp(0.0, 1.0),
            (v - v0 as f64).clamp(0.0, 1.0),
        );
        let at = |uu: usize, vv: usize| {
            let mut p = [0usize; 3];
            p[n_axis] = index;
            p[u_axis] = uu;
            p[v_axis] = vv;
            volume.value(p[0], p[1], p[2]).unwrap_or(0.0) as f64
        };
        let top = at(u0, v0) * (1.0 - fu) + at(u1, v0) * fu;
        let bottom = at(u0, v1) * (1.0 - fu) + at(u1, v1) * fu;
        (top * (1.0 - fv) + bottom * fv) as f32
    };
    let mut values = Vec::with_capacity(width * height);
    for row in 0..height {
        let mut v = row as f64 * pixel_mm / spacing[v_axis];
        if v_sign < 0.0 {
            v = (dims[v_axis] - 1) as f64 - v;
        }
        for column in 0..width {
            let mut u = column as f64 * pixel_mm / spacing[u_axis];
            if u_sign < 0.0 {
                u = (dims[u_axis] - 1) as f64 - u;
            }
            values.push(sample(u, v));
        }
    }
    DisplaySlice {
        width,
        height,
        pixel_mm,
        values,
        index,
        count,
    }
}

/// Where a point in LPS mm falls in [`display_slice`]'s picture of `plane`: (column, row) in pixels, unclamped
/// (a point off the slice's plane is projected along its normal).
pub fn pixel_at(volume: &CtVolume, plane: Plane, lps: Vector3<f64>) -> (f64, f64) {
    let (x_dir, y_dir, _) = plane.axes();
    let (u_axis, u_sign) = voxel_axis_along(volume, x_dir);
    let (v_axis, v_sign) = voxel_axis_along(volume, y_dir);
    let dims = volume.dims();
    let spacing = volume.spacing();
    let pixel_mm = spacing[u_axis].min(spacing[v_axis]);
    let voxel = volume.world_to_voxel(lps);
    let along = |axis: usize, sign: f64| {
        let c = voxel[axis];
        let c = if sign < 0.0 {
            (dims[axis] - 1) as f64 - c
        } else {
            c
        };
        c * spacing[axis] / pixel_mm
    };
    (along(u_axis, u_sign), along(v_axis, v_sign))
}

/// Voxel index along the axis nearest the plane's normal for a point in LPS mm (rounded, unclamped).
pub fn index_at(volume: &CtVolume, plane: Plane, lps: Vector3<f64>) -> i64 {
    let (_, _, normal) = plane.axes();
    let (axis, _) = voxel_axis_along(volume, normal);
    volume.world_to_voxel(lps)[axis].round() as i64
}

/// Window/level to 8-bit grey: `centre ± width/2` maps to 0..255.
pub fn window(values: &[f32], centre: f64, width: f64) -> Vec<u8> {
    let lo = centre - width / 2.0;
    values
        .iter()
        .map(|&v| {
            (((f64::from(v) - lo) / width) * 255.0)
                .round()
                .clamp(0.0, 255.0) as u8
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::Voxels;
    use nalgebra::Matrix3;

    /// 4 × 3 × 2 voxels, value = 100 i + 10 j + k, 1 × 2 × 3 mm.
    fn volume(direction: Matrix3<f64>) -> CtVolume {
        let mut v = Vec::new();
        for k in 0..2 {
            for j in 0..3 {
                for i in 0..4 {
                    v.push((100 * i + 10 * j + k) as i16);
                }
            }
        }
        CtVolume::new(
            [4, 3, 2],
            [1.0, 2.0, 3.0],
            [0.0; 3],
            direction,
            Voxels::I16(v),
        )
        .unwrap()
    }

    #[test]
    fn axial_slices_follow_the_radiological_convention() {
        let s = display_slice(&volume(Matrix3::identity()), Plane::Axial, 1);
        // i runs to the patient's left (+x): left to right on screen; j to posterior (+y): downwards.
        assert_eq!((s.width, s.height, s.pixel_mm, s.count), (4, 5, 1.0, 2));
        assert_eq!(s.values[0], 1.0);
        assert_eq!(s.values[3], 301.0);
        // Row 2 of the display is 2 mm down: voxel j = 1.
        assert_eq!(s.values[2 * 4], 11.0);
        assert_eq!(s.values[4 * 4], 21.0);
        // Row 1 is halfway between j = 0 and j = 1.
        assert_eq!(s.values[4], 6.0);
    }

    #[test]
    fn flipped_axes_are_turned_back_for_display() {
        // NIfTI-style LPS direction diag(−1, −1, 1): i runs to the patient's right.
        let s = display_slice(
            &volume(Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0))),
            Plane::Axial,
            0,
        );
        assert_eq!(
            s.values[0], 320.0,
            "top-left is the patient's right-anterior corner"
        );
        let coronal = display_slice(&volume(Matrix3::identity()), Plane::Coronal, 2);
        // Superior (+z, k = 1) at the top.
        assert_eq!(coronal.values[0], 21.0);
        assert_eq!(coronal.values[(coronal.height - 1) * coronal.width], 20.0);
        assert_eq!(coronal.height, 4);
    }

    #[test]
    fn a_point_lands_on_the_pixel_that_shows_it() {
        // Each voxel centre inside the volume, in each plane and with flipped axes, is where the picture shows
        // that voxel's value (at the volume's far edges the picture's rounded extent clamps).
        for direction in [
            Matrix3::identity(),
            Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0)),
        ] {
            let values = (0..5)
                .flat_map(|k| {
                    (0..6).flat_map(move |j| (0..7).map(move |i| (100 * i + 10 * j + k) as i16))
                })
                .collect();
            let v = CtVolume::new(
                [7, 6, 5],
                [1.0, 2.0, 3.0],
                [0.0; 3],
                direction,
                Voxels::I16(values),
            )
            .unwrap();
            for plane in [Plane::Axial, Plane::Coronal, Plane::Sagittal] {
                for (i, j, k) in [(1, 1, 1), (5, 4, 3), (3, 2, 1), (2, 4, 2)] {
                    let lps = v.voxel_to_world(Vector3::new(i as f64, j as f64, k as f64));
                    let slice = display_slice(&v, plane, index_at(&v, plane, lps) as usize);
                    let (column, row) = pixel_at(&v, plane, lps);
                    // The values are linear in i, j and k, so the picture read bilinearly at the point is
                    // exactly the voxel's value wherever the point falls between pixels.
                    let at = |c: usize, r: usize| slice.values[r * slice.width + c] as f64;
                    let (c0, r0) = (column.floor() as usize, row.floor() as usize);
                    let (c1, r1) = (
                        (c0 + 1).min(slice.width - 1),
                        (r0 + 1).min(slice.height - 1),
                    );
                    let (fc, fr) = (column - c0 as f64, row - r0 as f64);
                    let value = (at(c0, r0) * (1.0 - fc) + at(c1, r0) * fc) * (1.0 - fr)
                        + (at(c0, r1) * (1.0 - fc) + at(c1, r1) * fc) * fr;
                    assert!(
                        (value - (100 * i + 10 * j + k) as f64).abs() < 1e-4,
                        "voxel ({i}, {j}, {k}) in the {plane:?} plane"
                    );
                }
            }
        }
    }

    #[test]
    fn windows_map_to_eight_bits() {
        assert_eq!(
            window(&[-1350.0, -600.0, 150.0, 3000.0], -600.0, 1500.0),
            vec![0, 128, 255, 255]
        );
    }
}
