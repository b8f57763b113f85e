//! Which voxels of a ready-made mask are airway. Masks come as a single label (1, or 255), as a probability map
//! (0 to 1), or as a label map of several structures (a segmentation tool's output: trachea, bronchi, lobes,
//! vessels): taking every non-zero voxel of the last would make the lungs airway, so it is refused unless the
//! airway's labels are named.

use std::collections::BTreeMap;

use super::SegmentationError;
use crate::volume::{VoxelGrid, VoxelMask};
use crate::{CtVolume, Voxels};

/// Which voxels of a ready-made mask are airway.
#[derive(Debug, Clone, Copy, Default)]
pub enum MaskLabels<'a> {
    /// Every non-zero voxel of a mask with one label; above 0.5 in a probability map. A label map with several
    /// labels is refused.
    #[default]
    Any,
    /// The voxels with one of these labels.
    Only(&'a [i32]),
}

/// The airway's voxels of `labels`, and what was taken, for the report.
pub fn airway_of(
    labels: &CtVolume,
    which: MaskLabels<'_>,
) -> Result<(VoxelMask, String), SegmentationError> {
    let (mask, choice) = match labels.voxels() {
        Voxels::I16(v) => airway_in(labels, v, which)?,
        Voxels::F32(v) => airway_in(labels, v, which)?,
    };
    if mask.count() == 0 {
        return Err(SegmentationError::EmptyMask);
    }
    Ok((mask, choice))
}

fn airway_in<T: Copy + Into<f32>>(
    labels: &CtVolume,
    voxels: &[T],
    which: MaskLabels<'_>,
) -> Result<(VoxelMask, String), SegmentationError> {
    let values = || voxels.iter().map(|&x| -> f32 { x.into() });
    let taking = |airway: &dyn Fn(f32) -> bool| VoxelMask {
        grid: VoxelGrid::of(labels),
        inside: values().map(airway).collect(),
    };
    let counts = || {
        let mut counts = BTreeMap::new();
        for x in values().filter(|&x| x != 0.0) {
            *counts.entry(x as i64).or_insert(0usize) += 1;
        }
        counts
    };
    match which {
        MaskLabels::Only(wanted) => {
            let mask = taking(&|x| wanted.iter().any(|&l| x == l as f32));
            if mask.count() == 0 {
                return Err(SegmentationError::NoSuchLabel(
                    wanted.to_vec(),
                    listed(&counts()),
                ));
            }
            let choice = format!("ready-made mask: the voxels labelled {wanted:?} are airway");
            Ok((mask, choice))
        }
        MaskLabels::Any if !values().all(|x| x.fract() == 0.0 && x.abs() < 1e9) => Ok((
            VoxelMask::from_volume(labels, 0.5),
            "ready-made mask with fractional values (a probability map): every voxel above 0.5 is airway"
                .to_string(),
        )),
        MaskLabels::Any => {
            let counts = counts();
            if counts.len() > 1 {
                return Err(SegmentationError::SeveralLabels(listed(&counts)));
            }
            let choice = match counts.keys().next() {
                Some(label) => format!("ready-made mask: every voxel labelled {label} is airway"),
                None => String::new(),
            };
            Ok((taking(&|x| x != 0.0), choice))
        }
    }
}

/// "1 (120 345 voxels), 2 (…)", the largest first, at most eight.
fn listed(counts: &BTreeMap<i64, usize>) -> String {
    if counts.is_empty() {
        return "none: every voxel is 0".to_string();
    }
    let mut by_size: Vec<(&i64, &usize)> = counts.iter().collect();
    by_size.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
    let mut text: Vec<String> = by_size
        .iter()
        .take(8)
        .map(|(label, n)| format!("{label} ({n} voxels)"))
        .collect();
    if by_size.len() > 8 {
        text.push(format!("and {} more", by_size.len() - 8));
    }
    text.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn volume(values: Voxels) -> CtVolume {
        CtVolume::new([4, 1, 1], [1.0; 3], [0.0; 3], Matrix3::identity(), values).unwrap()
    }

    #[test]
    fn one_label_or_a_probability_map_is_taken_whole() {
        let (mask, choice) =
            airway_of(&volume(Voxels::I16(vec![0, 255, 255, 0])), MaskLabels::Any).unwrap();
        assert_eq!(mask.inside, [false, true, true, false]);
        assert!(choice.contains("labelled 255"), "{choice}");
        let map = volume(Voxels::F32(vec![0.1, 0.7, 0.4, 1.0]));
        let (mask, choice) = airway_of(&map, MaskLabels::Any).unwrap();
        assert_eq!(mask.inside, [false, true, false, true]);
        assert!(choice.contains("probability"), "{choice}");
    }

    #[test]
    fn a_label_map_needs_the_airway_named() {
        let map = volume(Voxels::I16(vec![0, 1, 2, 2]));
        let err = airway_of(&map, MaskLabels::Any).unwrap_err().to_string();
        assert!(
            err.contains("2 (2 voxels), 1 (1 voxels)") && err.contains("name the airway's"),
            "{err}"
        );
        let (mask, _) = airway_of(&map, MaskLabels::Only(&[2])).unwrap();
        assert_eq!(mask.inside, [false, false, true, true]);
        let (mask, _) = airway_of(&map, MaskLabels::Only(&[1, 2])).unwrap();
        assert_eq!(mask.inside, [false, true, true, true]);
        let err = airway_of(&map, MaskLabels::Only(&[7]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("[7]") && err.contains("2 (2 voxels)"), "{err}");
        let empty = volume(Voxels::I16(vec![0; 4]));
        assert!(matches!(
            airway_of(&empty, MaskLabels::Any),
            Err(SegmentationError::EmptyMask)
        ));
    }
}
