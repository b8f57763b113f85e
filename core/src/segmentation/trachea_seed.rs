//! Finding the trachea without a click: in the upper axial slices it is a round air region, away from the
//! slice border (outside air touches it), near the body's left–right centre, that carries on from slice to slice
//! for centimetres. The lungs' apices are air too, but lateral and (at a −900 HU cut) patchy; the oesophagus may
//! hold a little air, but not over several centimetres at tracheal width.

use nalgebra::Vector3;
use serde::Serialize;

use crate::volume::{CtVolume, VoxelGrid};

#[derive(Debug, Clone, Copy)]
pub struct SeedOptions {
    /// Air is below this, HU.
    pub air_below_hu: f32,
    /// A tracheal cross-section is this wide, mm (smallest and largest equivalent diameter).
    pub diameter_mm: (f64, f64),
    /// The trachea must be followed over at least this length, mm.
    pub min_length_mm: f64,
    /// Look only in this fraction of the volume's head–foot extent, from the head end.
    pub search_fraction: f64,
}

impl Default for SeedOptions {
    fn default() -> Self {
        Self {
            air_below_hu: -900.0,
            diameter_mm: (6.0, 32.0),
            min_length_mm: 15.0,
            search_fraction: 0.6,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct TracheaSeed {
    pub voxel: [usize; 3],
    pub position_mm: [f64; 3],
    /// Over how many mm, from the first slice where it was seen, the round air region was followed.
    pub followed_mm: f64,
    /// Mean equivalent diameter of the cross-sections, mm.
    pub diameter_mm: f64,
    /// Median HU of the tracheal air: the airway's own air level.
    pub air_level_hu: f32,
    /// How many candidate tracks (round air regions followed across slices) were weighed.
    pub candidates: usize,
}

#[derive(Debug, Clone)]
struct Section {
    centroid: Vector3<f64>,
    diameter: f64,
    /// The section's darkest voxel, a safe seed.
    darkest: usize,
    values: Vec<f32>,
}

#[derive(Debug, Clone, Default)]
struct Track {
    sections: Vec<Section>,
}

/// The voxel index of in-plane coordinates `(u, v)` on slice `s` along `axis`.
fn slice_index(grid: &VoxelGrid, axis: usize, s: usize, u: usize, v: usize) -> usize {
    let (a, b) = in_plane(axis);
    let mut ijk = [0usize; 3];
    ijk[axis] = s;
    ijk[a] = u;
    ijk[b] = v;
    grid.index(ijk)
}

fn in_plane(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// The round, border-free air regions of one slice.
fn sections(
    volume: &CtVolume,
    grid: &VoxelGrid,
    axis: usize,
    s: usize,
    o: &SeedOptions,
) -> Vec<Section> {
    let (a, b) = in_plane(axis);
    let (nu, nv) = (grid.dims[a], grid.dims[b]);
    let pixel_area = grid.spacing[a] * grid.spacing[b];
    let (dmin, dmax) = o.diameter_mm;
    let area_range = (
        std::f64::consts::PI * (dmin / 2.0).powi(2),
        std::f64::consts::PI * (dmax / 2.0).powi(2),
    );
    let value = |u: usize, v: usize| {
        volume
            .voxels()
            .get(slice_index(grid, axis, s, u, v))
            .unwrap_or(f32::MAX)
    };
    let mut label = vec![false; nu * nv];
    let mut found = Vec::new();
    let mut stack = Vec::new();
    for v0 in 0..nv {
        for u0 in 0..nu {
            if label[v0 * nu + u0] || value(u0, v0) >= o.air_below_hu {
                continue;
            }
            label[v0 * nu + u0] = true;
            stack.push((u0, v0));
            let mut pixels = Vec::new();
            let mut border = false;
            let too_big = (area_range.1 / pixel_area * 4.0) as usize;
            while let Some((u, v)) = stack.pop() {
                pixels.push((u, v));
                border |= u == 0 || v == 0 || u + 1 == nu || v + 1 == nv;
                let around = [
                    (u.wrapping_sub(1), v),
                    (u + 1, v),
                    (u, v.wrapping_sub(1)),
                    (u, v + 1),
                ];
                for (x, y) in around {
                    if x < nu && y < nv && !label[y * nu + x] && value(x, y) < o.air_below_hu {
                        label[y * nu + x] = true;
                        stack.push((x, y));
                    }
                }
            }
            let area = pixels.len() as f64 * pixel_area;
            if border || pixels.len() > too_big || area < area_range.0 || area > area_range.1 {
                continue;
            }
            // Roundness: the pixels fill most of the ellipse inscribed in their bounding box.
            let (umin, umax) = pixels
                .iter()
                .fold((usize::MAX, 0), |(l, h), p| (l.min(p.0), h.max(p.0)));
            let (vmin, vmax) = pixels
                .iter()
                .fold((usize::MAX, 0), |(l, h), p| (l.min(p.1), h.max(p.1)));
            let (w, h) = (
                (umax - umin + 1) as f64 * grid.spacing[a],
                (vmax - vmin + 1) as f64 * grid.spacing[b],
            );
            let fill = area / (std::f64::consts::PI * w * h / 4.0);
            if fill < 0.6 || w.max(h) > 2.0 * w.min(h) {
                continue;
            }
            let mut centroid = Vector3::zeros();
            let mut darkest = (f32::MAX, 0usize);
            let mut values = Vec::with_capacity(pixels.len());
            for &(u, v) in &pixels {
                let n = slice_index(grid, axis, s, u, v);
                centroid += grid.position(n);
                let x = value(u, v);
                values.push(x);
                if x < darkest.0 {
                    darkest = (x, n);
                }
            }
            found.push(Section {
                centroid: centroid / pixels.len() as f64,
                diameter: 2.0 * (area / std::f64::consts::PI).sqrt(),
                darkest: darkest.1,
                values,
            });
        }
    }
    found
}

/// The body's left–right centre: the mean x (LPS) of soft-tissue voxels over the searched slices.
fn body_centre_x(volume: &CtVolume, grid: &VoxelGrid, axis: usize, slices: &[usize]) -> f64 {
    let (a, b) = in_plane(axis);
    let (mut sum, mut count) = (0.0, 0usize);
    for &s in slices.iter().step_by(4) {
        for v in (0..grid.dims[b]).step_by(2) {
            for u in (0..grid.dims[a]).step_by(2) {
                let n = slice_index(grid, axis, s, u, v);
                if volume.voxels().get(n).unwrap_or(f32::MIN) > -500.0 {
                    sum += grid.position(n).x;
                    count += 1;
                }
            }
        }
    }
    if count == 0 {
        grid.voxel_to_world(grid.dims.map(|d| (d as f64 - 1.0) / 2.0).into())
            .x
    } else {
        sum / count as f64
    }
}

/// Finds the trachea and a seed voxel inside it, or says why not.
pub fn find_trachea(volume: &CtVolume, options: &SeedOptions) -> Result<TracheaSeed, String> {
    let grid = VoxelGrid::of(volume);
    let (axis, up) = grid.axial_axis();
    let n = grid.dims[axis];
    let searched = ((n as f64 * options.search_fraction).ceil() as usize).clamp(1, n);
    // From the head end downwards.
    let slices: Vec<usize> = if up {
        (n - searched..n).rev().collect()
    } else {
        (0..searched).collect()
    };
    let step_mm = grid.spacing[axis];
    let mut open: Vec<Track> = Vec::new();
    let mut closed: Vec<Track> = Vec::new();
    for &s in &slices {
        let found = sections(volume, &grid, axis, s, options);
        let mut next_open = Vec::new();
        let mut used = vec![false; found.len()];
        for mut track in open.drain(..) {
            let last = track.sections.last().expect("tracks are never empty");
            let near = found
                .iter()
                .enumerate()
                .filter(|(i, _)| !used[*i])
                .min_by(|x, y| {
                    (x.1.centroid - last.centroid)
                        .norm()
                        .total_cmp(&(y.1.centroid - last.centroid).norm())
                });
            match near {
                Some((i, section))
                    if (section.centroid - last.centroid).norm()
                        < 0.5 * last.diameter.max(section.diameter) + step_mm =>
                {
                    used[i] = true;
                    track.sections.push(section.clone());
                    next_open.push(track);
                }
                _ => closed.push(track),
            }
        }
        for (i, section) in found.into_iter().enumerate() {
            if !used[i] {
                next_open.push(Track {
                    sections: vec![section],
                });
            }
        }
        open = next_open;
    }
    closed.extend(open);
    let centre_x = body_centre_x(volume, &grid, axis, &slices);
    let length = |t: &Track| t.sections.len() as f64 * step_mm;
    let candidates = closed.len();
    let score = |t: &Track| {
        let x = t.sections.iter().map(|s| s.centroid.x).sum::<f64>() / t.sections.len() as f64;
        length(t) - 2.0 * (x - centre_x).abs()
    };
    let best = closed
        .into_iter()
        .filter(|t| length(t) >= options.min_length_mm)
        .max_by(|a, b| score(a).total_cmp(&score(b)))
        .ok_or_else(|| {
            format!(
                "no trachea found: no round air region (below {} HU, {}–{} mm across, clear of the slice \
                 border) runs {} mm or more through the upper {:.0} % of the slices; give a seed or a ready-made \
                 airway mask",
                options.air_below_hu,
                options.diameter_mm.0,
                options.diameter_mm.1,
                options.min_length_mm,
                options.search_fraction * 100.0
            )
        })?;
    // A third of the way down the followed part: inside the trachea, clear of its upper end and of the carina.
    let at = &best.sections[best.sections.len() / 3];
    let mut values: Vec<f32> = best
        .sections
        .iter()
        .flat_map(|s| s.values.iter().copied())
        .collect();
    values.sort_by(f32::total_cmp);
    Ok(TracheaSeed {
        voxel: grid.coords(at.darkest),
        position_mm: grid.position(at.darkest).into(),
        followed_mm: length(&best),
        diameter_mm: best.sections.iter().map(|s| s.diameter).sum::<f64>()
            / best.sections.len() as f64,
        air_level_hu: values[values.len() / 2],
        candidates,
    })
}
