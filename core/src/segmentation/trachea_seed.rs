//! Finding the trachea without a click: in the upper axial slices it is a round air region, away from the
//! slice border (outside air touches it), near the body's left–right centre, that carries on from slice to slice
//! for centimetres. The lungs' apices are air too, but lateral and (at a −900 HU cut) patchy; the oesophagus may
//! hold a little air, but not over several centimetres at tracheal width.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::par_chunks;
use crate::volume::mask_runs::any_inside;
use crate::volume::{CtVolume, VoxelGrid, Voxels};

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
    /// Where the trachea ends there is at least this much lung on each side, mm², in the 80 × 100 mm windows
    /// beside it (lung fills most of them at the carina; the phantom's fill them: about 8000 mm²; the
    /// abdominal sample's bowel gas gives 1350 and 1584).
    pub lung_beside_mm2: f64,
    /// …or at least this much of anything aerated (below −400 HU, air included), mm², on each side: lung with
    /// severe emphysema is mostly below −950 HU, where the parenchyma's range ends (the abdominal sample gives
    /// 2484 and 2889: its bowel gas; the phantom's and an emphysematous chest's windows are nearly full, 7000+).
    pub aerated_beside_mm2: f64,
}

impl Default for SeedOptions {
    fn default() -> Self {
        Self {
            air_below_hu: -900.0,
            diameter_mm: (6.0, 32.0),
            min_length_mm: 15.0,
            search_fraction: 0.6,
            lung_beside_mm2: 2500.0,
            aerated_beside_mm2: 5000.0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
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
    /// Lung area (aerated parenchyma, −950 to −400 HU) left and right of the trachea's lowest followed section,
    /// mm².
    pub lung_beside_mm2: [f64; 2],
    /// Aerated area (below −400 HU, air included: emphysema) there, left and right, mm².
    pub aerated_beside_mm2: [f64; 2],
}

#[derive(Debug, Clone)]
struct Section {
    centroid: Vector3<f64>,
    diameter: f64,
    /// The section's darkest voxel, a safe seed.
    darkest: usize,
    values: Vec<f32>,
    /// The slice it lies on.
    slice: usize,
}

#[derive(Debug, Clone, Default)]
struct Track {
    sections: Vec<Section>,
}

/// How the axial slices are read: every `step`-th pixel in each in-plane direction, so that the pixels are
/// about a millimetre (a trachea is 15–25 mm across; finer pixels only cost time here).
struct Sampling {
    axis: usize,
    /// Grid strides along the axis and the two in-plane directions (sampled pixels).
    stride: [usize; 3],
    /// Sampled pixels per in-plane direction.
    nu: usize,
    nv: usize,
    /// Sampled pixel size, mm.
    du: f64,
    dv: f64,
    /// Grid voxels per sampled pixel, in-plane.
    step: (usize, usize),
}

impl Sampling {
    fn new(grid: &VoxelGrid, axis: usize) -> Self {
        let (a, b) = VoxelGrid::in_plane_axes(axis);
        let strides = [1, grid.dims[0], grid.dims[0] * grid.dims[1]];
        let step = |d: usize| ((1.0 / grid.spacing[d]).round() as usize).max(1);
        let (sa, sb) = (step(a), step(b));
        Self {
            axis,
            stride: [strides[axis], strides[a] * sa, strides[b] * sb],
            nu: grid.dims[a].div_ceil(sa),
            nv: grid.dims[b].div_ceil(sb),
            du: grid.spacing[a] * sa as f64,
            dv: grid.spacing[b] * sb as f64,
            step: (sa, sb),
        }
    }

    #[inline]
    fn index(&self, s: usize, u: usize, v: usize) -> usize {
        s * self.stride[0] + u * self.stride[1] + v * self.stride[2]
    }
}

/// The round, border-free air regions of one slice.
fn sections<T: Copy + Into<f32>>(
    voxels: &[T],
    grid: &VoxelGrid,
    at: &Sampling,
    s: usize,
    o: &SeedOptions,
) -> Vec<Section> {
    let (nu, nv) = (at.nu, at.nv);
    let pixel_area = at.du * at.dv;
    let (dmin, dmax) = o.diameter_mm;
    let area_range = (
        std::f64::consts::PI * (dmin / 2.0).powi(2),
        std::f64::consts::PI * (dmax / 2.0).powi(2),
    );
    let value = |n: usize| -> f32 { voxels[n].into() };
    // The slice's air first, row by row: along a row the voxels are read in order and the comparison
    // vectorises, where the flood below would read them one by one. A pixel is cleared when the flood takes
    // it, so what is left set is air not yet labelled.
    let mut air = vec![false; nu * nv];
    for (v, row) in air.chunks_exact_mut(nu).enumerate() {
        let first = at.index(s, 0, v);
        if at.stride[1] == 1 {
            for (a, &x) in row.iter_mut().zip(&voxels[first..first + nu]) {
                *a = x.into() < o.air_below_hu;
            }
        } else {
            for (u, a) in row.iter_mut().enumerate() {
                *a = value(first + u * at.stride[1]) < o.air_below_hu;
            }
        }
    }
    let mut found = Vec::new();
    let mut stack = Vec::new();
    let mut pixels = Vec::new();
    let too_big = (area_range.1 / pixel_area * 4.0) as usize;
    let mut next = 0;
    while next < air.len() {
        // Air is a few per cent of a chest slice (the lung's noise below the cut): skip eight pixels at a time.
        const BLOCK: usize = 8;
        if next % BLOCK == 0 && next + BLOCK <= air.len() && !any_inside(&air[next..next + BLOCK]) {
            next += BLOCK;
            continue;
        }
        let at0 = next;
        next += 1;
        if !air[at0] {
            continue;
        }
        let (u0, v0) = (at0 % nu, at0 / nu);
        {
            air[at0] = false;
            stack.push((u0, v0));
            pixels.clear();
            let mut border = false;
            while let Some((u, v)) = stack.pop() {
                // A region already too big to be a trachea is labelled to the end but not kept.
                if pixels.len() <= too_big {
                    pixels.push((u, v));
                }
                border |= u == 0 || v == 0 || u + 1 == nu || v + 1 == nv;
                let around = [
                    (u.wrapping_sub(1), v),
                    (u + 1, v),
                    (u, v.wrapping_sub(1)),
                    (u, v + 1),
                ];
                for (x, y) in around {
                    if x < nu && y < nv && air[y * nu + x] {
                        air[y * nu + x] = false;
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
                (umax - umin + 1) as f64 * at.du,
                (vmax - vmin + 1) as f64 * at.dv,
            );
            let fill = area / (std::f64::consts::PI * w * h / 4.0);
            if fill < 0.6 || w.max(h) > 2.0 * w.min(h) {
                continue;
            }
            let mut centroid = Vector3::zeros();
            let mut darkest = (f32::MAX, 0usize);
            let mut values = Vec::with_capacity(pixels.len());
            for &(u, v) in &pixels {
                let n = at.index(s, u, v);
                centroid += grid.position(n);
                let x = value(n);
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
                slice: s,
            });
        }
    }
    found
}

/// Lung beside a tracheal section, on its slice, within 40 mm front to back of the section and from its own
/// width to 120 mm to the left and to the right: the area, mm², left and right, of aerated parenchyma (−950 to
/// −400 HU: lung tissue, not the pure air of bowel gas, the oesophagus or the outside, whose partial-volume rims
/// are thin), and of anything aerated (below −400 HU).
fn lungs_beside(
    value: &impl Fn(usize) -> f32,
    grid: &VoxelGrid,
    at: &Sampling,
    section: &Section,
) -> ([f64; 2], [f64; 2]) {
    let (a, b) = VoxelGrid::in_plane_axes(at.axis);
    let s = section.slice;
    let mut origin = Vector3::zeros();
    origin[at.axis] = s as f64;
    let p0 = grid.voxel_to_world(origin);
    let mut du = Vector3::zeros();
    du[a] = at.step.0 as f64;
    let mut dv = Vector3::zeros();
    dv[b] = at.step.1 as f64;
    let (eu, ev) = (
        grid.voxel_to_world(origin + du) - p0,
        grid.voxel_to_world(origin + dv) - p0,
    );
    let pixel = at.du * at.dv;
    let (mut parenchyma, mut aerated) = ([0.0; 2], [0.0; 2]);
    for v in 0..at.nv {
        for u in 0..at.nu {
            let d = p0 + eu * u as f64 + ev * v as f64 - section.centroid;
            let side = d.x.abs();
            if d.y.abs() > 40.0 || side < section.diameter || side > 120.0 {
                continue;
            }
            let hu = value(at.index(s, u, v));
            // LPS: +x is the patient's left.
            let side = usize::from(d.x <= 0.0);
            if hu < -400.0 {
                aerated[side] += pixel;
                if hu >= -950.0 {
                    parenchyma[side] += pixel;
                }
            }
        }
    }
    (parenchyma, aerated)
}

/// The body's left–right centre: the mean x (LPS) of soft-tissue voxels over the searched slices (the mean
/// voxel index, mapped: the grid's map to LPS is affine).
fn body_centre_x(
    value: &impl Fn(usize) -> f32,
    grid: &VoxelGrid,
    at: &Sampling,
    slices: &[usize],
) -> f64 {
    let (a, b) = VoxelGrid::in_plane_axes(at.axis);
    let (ra, rb) = at.step;
    let mut sum = Vector3::zeros();
    let mut count = 0usize;
    for &s in slices.iter().step_by(4) {
        for v in (0..at.nv).step_by(2) {
            for u in (0..at.nu).step_by(2) {
                if value(at.index(s, u, v)) > -500.0 {
                    let mut ijk = Vector3::zeros();
                    ijk[at.axis] = s as f64;
                    ijk[a] = (u * ra) as f64;
                    ijk[b] = (v * rb) as f64;
                    sum += ijk;
                    count += 1;
                }
            }
        }
    }
    if count == 0 {
        grid.voxel_to_world(grid.dims.map(|d| (d as f64 - 1.0) / 2.0).into())
            .x
    } else {
        grid.voxel_to_world(sum / count as f64).x
    }
}

/// Finds the trachea and a seed voxel inside it, or says why not.
pub fn find_trachea(volume: &CtVolume, options: &SeedOptions) -> Result<TracheaSeed, String> {
    match volume.voxels() {
        Voxels::I16(v) => find_in(volume, v, options),
        Voxels::F32(v) => find_in(volume, v, options),
    }
}

fn find_in<T: Copy + Into<f32> + Sync>(
    volume: &CtVolume,
    voxels: &[T],
    options: &SeedOptions,
) -> Result<TracheaSeed, String> {
    let value = |n: usize| -> f32 { voxels[n].into() };
    let grid = VoxelGrid::of(volume);
    let sampling = Sampling::new(&grid, grid.axial_axis().0);
    let (axis, up) = grid.axial_axis();
    let n = grid.dims[axis];
    let searched = ((n as f64 * options.search_fraction).ceil() as usize).clamp(1, n);
    // From the head end downwards, a slice every 3 mm or so: the trachea runs straight for centimetres, and a
    // track needs five sections to be long enough (most of the search's time is reading slices).
    let every = ((3.0 / grid.spacing[axis]).round() as usize).max(1);
    let slices: Vec<usize> = if up {
        (n - searched..n).rev().step_by(every).collect()
    } else {
        (0..searched).step_by(every).collect()
    };
    let step_mm = grid.spacing[axis] * every as f64;
    let mut open: Vec<Track> = Vec::new();
    let mut closed: Vec<Track> = Vec::new();
    // The slices' sections on every core, then the tracks through them in order.
    let found_per_slice = par_chunks::map_chunks(&slices, 1, 1, |_, chunk| {
        chunk
            .iter()
            .map(|&s| sections(voxels, &grid, &sampling, s, options))
            .collect::<Vec<_>>()
    })
    .into_iter()
    .flatten();
    for found in found_per_slice {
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
    let centre_x = body_centre_x(&value, &grid, &sampling, &slices);
    let length = |t: &Track| t.sections.len() as f64 * step_mm;
    let candidates = closed.len();
    let score = |t: &Track| {
        let x = t.sections.iter().map(|s| s.centroid.x).sum::<f64>() / t.sections.len() as f64;
        length(t) - 2.0 * (x - centre_x).abs()
    };
    let mut tracks: Vec<Track> = closed
        .into_iter()
        .filter(|t| length(t) >= options.min_length_mm)
        .collect();
    if tracks.is_empty() {
        return Err(format!(
            "no trachea found: no round air region (below {} HU, {}–{} mm across, clear of the slice \
             border) runs {} mm or more through the upper {:.0} % of the slices; give a seed or a ready-made \
             airway mask",
            options.air_below_hu,
            options.diameter_mm.0,
            options.diameter_mm.1,
            options.min_length_mm,
            options.search_fraction * 100.0
        ));
    }
    tracks.sort_by(|a, b| score(b).total_cmp(&score(a)));
    // The best-scoring track with lung on both sides where it ends (towards the carina).
    let mut weighed = Vec::new();
    let mut best = None;
    for t in tracks {
        let end = t.sections.last().expect("tracks are never empty");
        let (lung, aerated) = lungs_beside(&value, &grid, &sampling, end);
        if lung[0].min(lung[1]) >= options.lung_beside_mm2
            || aerated[0].min(aerated[1]) >= options.aerated_beside_mm2
        {
            best = Some((t, lung, aerated));
            break;
        }
        weighed.push(format!(
            "{:.0} mm long at x = {:.0} mm: {:.0} / {:.0} mm² of lung, {:.0} / {:.0} mm² aerated, left / right",
            length(&t),
            end.centroid.x,
            lung[0],
            lung[1],
            aerated[0],
            aerated[1]
        ));
    }
    let Some((best, lung, aerated)) = best else {
        return Err(format!(
            "no trachea found: {} round air tracks long enough, but none has lung (−950 to −400 HU, within \
             120 mm) of at least {:.0} mm², or {:.0} mm² of anything below −400 HU (emphysema), on both sides \
             where it ends ({}); the volume does not seem to show the chest; give a seed or a ready-made airway \
             mask",
            weighed.len(),
            options.lung_beside_mm2,
            options.aerated_beside_mm2,
            weighed.iter().take(3).cloned().collect::<Vec<_>>().join("; ")
        ));
    };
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
        lung_beside_mm2: lung,
        aerated_beside_mm2: aerated,
    })
}
