//! Stage 1 of the airway model: the airway lumen as a mask, from CT or from a ready-made mask.
//!
//! From CT: find the trachea ([`trachea_seed`]), grow from it with a rising threshold under explosion control
//! ([`region_growing`]), take the half-height edge ([`partial_volume`]), fill enclosed cavities
//! ([`morphology`]). A ready-made mask is reduced to its largest piece and its cavities filled, so that the later
//! stages see one solid whatever its source.

pub mod mask_labels;
pub mod morphology;
pub mod partial_volume;
pub mod region_growing;
pub mod trachea_seed;

use serde::{Deserialize, Serialize};

pub use mask_labels::MaskLabels;
pub use region_growing::{Growth, GrowthOptions, GrowthState, GrowthStep};
pub use trachea_seed::{SeedOptions, TracheaSeed};

use crate::progress::{Progress, Stopped};
use crate::volume::{CtVolume, MaskRuns, VoxelGrid, VoxelMask};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SegmentationError {
    #[error("{0}")]
    NoTrachea(String),
    #[error("the seed at {0:?} mm is outside the volume")]
    SeedOutside([f64; 3]),
    #[error("{0}")]
    Growth(String),
    #[error("the airway mask is empty: no voxel is labelled")]
    EmptyMask,
    #[error(
        "the mask holds several labels ({0}), as a label map of several structures does: name the airway's label \
         (or labels)"
    )]
    SeveralLabels(String),
    #[error("no voxel of the mask has a label in {0:?}; its labels are {1}")]
    NoSuchLabel(Vec<i32>, String),
    #[error(
        "the volume covers only {0:.0} mm from head to foot; the airway model needs the chest from the trachea to \
         the lobar bronchi (at least {1:.0} mm)"
    )]
    TooShort(f64, f64),
    #[error(transparent)]
    Stopped(#[from] Stopped),
}

#[derive(Debug, Clone, Copy, Default)]
pub struct SegmentationOptions {
    pub seed: SeedOptions,
    pub growth: GrowthOptions,
    /// A seed given by hand (LPS mm), instead of finding the trachea.
    pub seed_at: Option<[f64; 3]>,
}

/// How the mask was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentationMethod {
    /// Grown from the CT.
    RegionGrowing,
    /// Taken from a mask a segmentation tool made.
    ReadyMadeMask,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SegmentationReport {
    pub method: SegmentationMethod,
    pub trachea: Option<TracheaSeed>,
    pub seed_voxel: Option<[usize; 3]>,
    pub air_level_hu: Option<f32>,
    pub growth: Option<Growth>,
    pub leaks_undone: usize,
    pub partial_volume_voxels: usize,
    pub cavities_filled_voxels: usize,
    pub dropped_voxels: usize,
    pub volume_ml: f64,
    pub voxels: usize,
    /// What was done and why, in words.
    pub choices: Vec<String>,
}

/// Where the growth starts: the trachea found (or the seed given) and the air level it sets.
#[derive(Debug, Clone)]
pub struct GrowthStart {
    pub trachea: Option<TracheaSeed>,
    /// Grid index of the seed voxel.
    pub seed: usize,
    pub air_level_hu: f32,
    /// The trachea's width, measured or assumed, mm.
    pub trachea_mm: f64,
    /// How it was found, in words.
    pub choice: String,
}

/// Segments the airway lumen from CT: [`find_start`], then [`segment_from`].
pub fn segment_airway(
    ct: &CtVolume,
    options: &SegmentationOptions,
    progress: &Progress<'_>,
) -> Result<(VoxelMask, SegmentationReport), SegmentationError> {
    progress.enter("finding the trachea", 0.0)?;
    let start = find_start(ct, options)?;
    progress.enter("region growing", 0.2)?;
    segment_from(ct, &start, options, progress)
}

/// Finds the trachea (or takes the seed given) and the airway's air level.
pub fn find_start(
    ct: &CtVolume,
    options: &SegmentationOptions,
) -> Result<GrowthStart, SegmentationError> {
    let grid = VoxelGrid::of(ct);
    let (axis, _) = grid.axial_axis();
    let extent = grid.dims[axis] as f64 * grid.spacing[axis];
    const SHORTEST_MM: f64 = 40.0;
    if extent < SHORTEST_MM {
        return Err(SegmentationError::TooShort(extent, SHORTEST_MM));
    }
    let start = match options.seed_at {
        Some(p) => {
            let v = grid.world_to_voxel(p.into());
            let ijk = [0, 1, 2].map(|a| v[a].round());
            if (0..3).any(|a| ijk[a] < 0.0 || ijk[a] >= grid.dims[a] as f64) {
                return Err(SegmentationError::SeedOutside(p));
            }
            let ijk = ijk.map(|x| x as usize);
            let n = grid.index(ijk);
            let air = ct.voxels().get(n).unwrap_or(-1000.0).min(-900.0);
            GrowthStart {
                trachea: None,
                seed: n,
                air_level_hu: air,
                trachea_mm: options.growth.trachea_diameter_mm,
                choice: format!(
                    "seed given at {p:?} mm (voxel {ijk:?}); air level taken as {air} HU"
                ),
            }
        }
        None => {
            let t = trachea_seed::find_trachea(ct, &options.seed)
                .map_err(SegmentationError::NoTrachea)?;
            let choice = format!(
                "trachea found automatically: a round air region {:.1} mm across followed over {:.0} mm from \
                 the head end ({} candidate tracks weighed, the best-placed one with lung on both sides where it \
                 ends: {:.0} / {:.0} mm² of parenchyma, −950 to −400 HU, and {:.0} / {:.0} mm² of anything below \
                 −400 HU, left / right); seed at its darkest voxel a third of the way down; air level {} HU \
                 (median of its sections)",
                t.diameter_mm,
                t.followed_mm,
                t.candidates,
                t.lung_beside_mm2[0],
                t.lung_beside_mm2[1],
                t.aerated_beside_mm2[0],
                t.aerated_beside_mm2[1],
                t.air_level_hu
            );
            GrowthStart {
                seed: grid.index(t.voxel),
                air_level_hu: t.air_level_hu,
                trachea_mm: t.diameter_mm,
                trachea: Some(t),
                choice,
            }
        }
    };
    Ok(start)
}

/// Grows the airway from `start`, adds its partial-volumed edge and fills its cavities.
pub fn segment_from(
    ct: &CtVolume,
    start: &GrowthStart,
    options: &SegmentationOptions,
    progress: &Progress<'_>,
) -> Result<(VoxelMask, SegmentationReport), SegmentationError> {
    let grid = VoxelGrid::of(ct);
    let (seed, air_level, trachea_mm) = (start.seed, start.air_level_hu, start.trachea_mm);
    if seed >= grid.len() {
        return Err(SegmentationError::Growth(format!(
            "the seed voxel (index {seed}) is outside the grid of {:?} voxels",
            grid.dims
        )));
    }
    let trachea = start.trachea.clone();
    let mut choices = vec![start.choice.clone()];
    let (mut mask, growth, state) =
        region_growing::grow(ct, seed, air_level, trachea_mm, &options.growth, progress).map_err(
            |e| match e {
                region_growing::GrowthError::Failed(why) => SegmentationError::Growth(why),
                region_growing::GrowthError::Stopped(s) => SegmentationError::Stopped(s),
            },
        )?;
    progress.enter("partial-volume edge", 0.8)?;
    if growth.outside_air_voxels > 0 {
        choices.push(format!(
            "the air joined to the seed ran beyond {} ml (an open tracheostomy or mouth joins the airway to the air \
             outside the body): the air joined to the border of its axial slice, {:.0} ml, was barred, and the \
             airway grown without it (slices where the opening lies lose their airway with it)",
            options.growth.max_airway_ml,
            growth.outside_air_voxels as f64 * grid.voxel_volume_mm3() / 1000.0
        ));
    }
    choices.push(format!(
        "6-connected region growing, threshold raised from {} to {} HU in {} HU steps; a piece admitted in one \
         step whose wave front grew wider than {:.0} % of the trachea's cross-section ({:.1} mm across, {}), \
         or larger than {:.0} % of the region (and {} ml), or that reached a leak already undone, was taken as a \
         leak, undone and barred: {} undone ({:.1} ml followed before they were known)",
        growth.steps[0].threshold_hu,
        growth.final_threshold_hu,
        options.growth.step_hu,
        options.growth.leak_front_share * 100.0,
        growth.trachea_mm,
        if growth.trachea_mm > trachea_mm {
            "its section through the seed in the first region, wider than it was measured"
        } else if trachea.is_some() {
            "measured"
        } else {
            "assumed: the seed was given by hand"
        },
        options.growth.leak_share * 100.0,
        options.growth.leak_min_ml,
        growth.leaks_undone,
        growth.steps.iter().map(|s| s.undone_ml).sum::<f64>()
    ));
    // The region's runs on another thread of the pool while this one takes the edge; the edge's few voxels
    // are merged in after.
    let (region_runs, edge) = rayon::join(
        || MaskRuns::of_voxels(grid.dims, state.region()),
        || partial_volume::add_half_height_edge(&mut mask, ct, air_level, state.rim()),
    );
    choices.push(format!(
        "{} boundary voxels added at half height between the air level and the brightest tissue next to them \
         (the partial-volume edge)",
        edge.len()
    ));
    // The mask's runs from the voxels the growth and the edge took, not from a scan of the whole grid.
    let runs = region_runs.union(&MaskRuns::of_voxels(grid.dims, edge.iter().copied()));
    let filled = morphology::fill_cavities_of(&mut mask, &runs);
    choices.push(format!("{filled} voxels of enclosed cavities filled"));
    let edge = edge.len();
    let leaks = growth.leaks_undone;
    // Counted as they were added: a count of the mask would read every voxel of the CT's grid again.
    let voxels = growth.voxels + edge + filled;
    let volume_ml = voxels as f64 * grid.voxel_volume_mm3() / 1000.0;
    Ok((
        mask,
        SegmentationReport {
            method: SegmentationMethod::RegionGrowing,
            trachea,
            seed_voxel: Some(grid.coords(seed)),
            air_level_hu: Some(air_level),
            growth: Some(growth),
            leaks_undone: leaks,
            partial_volume_voxels: edge,
            cavities_filled_voxels: filled,
            dropped_voxels: 0,
            volume_ml,
            voxels,
            choices,
        },
    ))
}

/// Takes a ready-made airway mask (the voxels with the airway's labels, see [`MaskLabels`]): its largest piece,
/// cavities filled.
pub fn clean_mask(
    labels: &CtVolume,
    which: MaskLabels<'_>,
    progress: &Progress<'_>,
) -> Result<(VoxelMask, SegmentationReport), SegmentationError> {
    progress.enter("reading the mask's labels", 0.0)?;
    let (mut mask, taken) = mask_labels::airway_of(labels, which)?;
    progress.enter("largest piece", 0.4)?;
    let dropped = morphology::keep_largest_component(&mut mask);
    progress.enter("filling cavities", 0.7)?;
    let filled = morphology::fill_cavities(&mut mask);
    let choices = vec![
        taken,
        format!("largest 6-connected piece kept ({dropped} voxels in other pieces dropped)"),
        format!("{filled} voxels of enclosed cavities filled"),
    ];
    let (volume_ml, voxels) = (mask.volume_ml(), mask.count());
    Ok((
        mask,
        SegmentationReport {
            method: SegmentationMethod::ReadyMadeMask,
            trachea: None,
            seed_voxel: None,
            air_level_hu: None,
            growth: None,
            leaks_undone: 0,
            partial_volume_voxels: 0,
            cavities_filled_voxels: filled,
            dropped_voxels: dropped,
            volume_ml,
            voxels,
            choices,
        },
    ))
}
