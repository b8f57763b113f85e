//! Segmentation on a synthetic chest CT that has what the phantom lacks and every patient's CT has: a body
//! outline with outside air around it, the couch (with a round air channel running the whole scan, longer and
//! better centred than the trachea), the spine, the descending aorta with contrast, an oesophagus holding a
//! 60 mm column of air, stomach gas, lungs whose bronchial walls are thinner than a voxel (so the lumen touches
//! the lung at the first thresholds), 1.25 × 1.25 × 2 mm voxels and noise. The trachea must be found without a
//! click and grown without leaking into any of them: stored head first or feet first; with a tracheostomy,
//! whose channel joins the airway's air to the air outside the body; with lungs of severe emphysema, mostly
//! below −950 HU; intubated, with an endotracheal tube in the trachea.

use carina_core::segmentation::{self, SegmentationOptions};
use carina_core::volume::VoxelGrid;
use carina_core::{CtVolume, Voxels};
use nalgebra::{Matrix3, Point3, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

const DIMS: [usize; 3] = [272, 224, 150];
const SPACING: [f64; 3] = [1.25, 1.25, 2.0];
/// LPS mm of voxel (0, 0, 0) when stored head first: the top slice is at z = 0 and cuts the trachea.
const ORIGIN: [f64; 3] = [-169.375, -139.375, -298.0];

/// The bronchial tree: (from, to, radius), mm. The trachea runs in from above the scan.
const AIRWAY: [([f64; 3], [f64; 3], f64); 7] = [
    ([0.0, -25.0, 10.0], [0.0, -25.0, -130.0], 9.0),
    ([0.0, -25.0, -130.0], [45.0, -20.0, -170.0], 6.0),
    ([0.0, -25.0, -130.0], [-40.0, -20.0, -160.0], 6.5),
    ([45.0, -20.0, -170.0], [70.0, -30.0, -140.0], 4.0),
    ([45.0, -20.0, -170.0], [70.0, 0.0, -215.0], 4.5),
    ([-40.0, -20.0, -160.0], [-70.0, -30.0, -130.0], 4.0),
    ([-40.0, -20.0, -160.0], [-70.0, 0.0, -205.0], 4.5),
];

/// A tracheostomy: an air channel from the front of the neck into the trachea, so that the airway's air is
/// joined to the air outside the body.
const STOMA: ([f64; 3], [f64; 3], f64) = ([0.0, -25.0, -20.0], [0.0, -115.0, -20.0], 5.0);

fn tube_distance(p: &Point3<f64>, &(a, b, r): &([f64; 3], [f64; 3], f64)) -> f64 {
    let (a, b) = (Point3::from(a), Point3::from(b));
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm() - r
}

/// An endotracheal tube: its axis in the trachea (x, y), its tip, and the radii of its lumen and outer wall, mm.
const TUBE: ([f64; 2], f64, f64, f64) = ([0.0, -27.0], -95.0, 4.0, 5.5);

/// Distance to the tube's plastic (0 inside it), mm.
fn tube_wall_distance(p: &Point3<f64>) -> f64 {
    let ([x, y], tip, inner, outer) = TUBE;
    let r = ((p.x - x).powi(2) + (p.y - y).powi(2)).sqrt();
    let radial = (inner - r).max(r - outer).max(0.0);
    let along = (tip - p.z).max(0.0);
    radial.hypot(along)
}

/// Signed distance to the airway's lumen surface, mm (negative inside).
fn airway_distance(p: &Point3<f64>) -> f64 {
    AIRWAY
        .iter()
        .map(|tube| tube_distance(p, tube))
        .fold(f64::INFINITY, f64::min)
}

fn in_ellipse(dx: f64, dy: f64, a: f64, b: f64) -> bool {
    (dx / a).powi(2) + (dy / b).powi(2) <= 1.0
}

fn in_lung(p: &Point3<f64>) -> bool {
    let lung = |cx: f64| {
        ((p.x - cx) / 60.0).powi(2) + ((p.y - 5.0) / 75.0).powi(2) + ((p.z + 155.0) / 115.0).powi(2)
            <= 1.0
    };
    lung(75.0) || lung(-75.0)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Tissue {
    OutsideAir,
    Couch,
    CouchChannel,
    Body,
    Spine,
    Aorta,
    OesophagusAir,
    StomachGas,
    Lung,
}

/// What lies at `p` apart from the airway and its wall.
fn tissue(p: &Point3<f64>) -> Tissue {
    let (x, y, z) = (p.x, p.y, p.z);
    if !in_ellipse(x, y, 150.0, 105.0) {
        if in_ellipse(x, y - 123.0, 5.0, 5.0) {
            return Tissue::CouchChannel;
        }
        if x.abs() <= 160.0 && (116.0..=130.0).contains(&y) {
            return Tissue::Couch;
        }
        return Tissue::OutsideAir;
    }
    if in_ellipse(x, y - 75.0, 18.0, 18.0) {
        return Tissue::Spine;
    }
    if in_ellipse(x - 25.0, y - 40.0, 11.0, 11.0) && (-280.0..=-60.0).contains(&z) {
        return Tissue::Aorta;
    }
    if in_ellipse(x + 5.0, y - 12.0, 3.5, 3.5) && (-100.0..=-40.0).contains(&z) {
        return Tissue::OesophagusAir;
    }
    if ((x - 50.0) / 40.0).powi(2) + ((y + 40.0) / 30.0).powi(2) + ((z + 300.0) / 25.0).powi(2)
        <= 1.0
    {
        return Tissue::StomachGas;
    }
    if in_lung(p) && !in_ellipse(x + 5.0, y - 12.0, 7.0, 7.0) {
        return Tissue::Lung;
    }
    Tissue::Body
}

fn hu_of(t: Tissue, lung_hu: f64) -> f64 {
    match t {
        Tissue::OutsideAir | Tissue::CouchChannel | Tissue::OesophagusAir | Tissue::StomachGas => {
            -1000.0
        }
        Tissue::Couch => 150.0,
        Tissue::Body => 40.0,
        Tissue::Spine => 700.0,
        Tissue::Aorta => 250.0,
        Tissue::Lung => lung_hu,
    }
}

struct Chest {
    ct: CtVolume,
    grid: VoxelGrid,
}

/// How the chest is made.
#[derive(Debug, Clone, Copy)]
struct Case {
    /// Stored feet first (slice index rising towards the feet) rather than head first.
    feet_first: bool,
    tracheostomy: bool,
    /// Intubated: an endotracheal tube in the trachea, down to 35 mm above the carina.
    intubated: bool,
    /// The noise's standard deviation, HU.
    noise_hu: f64,
    /// The lung's mean, HU: −850 healthy, −965 severe emphysema (most of it below −950).
    lung_hu: f64,
}

impl Case {
    const HEALTHY: Case = Case {
        feet_first: false,
        tracheostomy: false,
        intubated: false,
        noise_hu: 20.0,
        lung_hu: -850.0,
    };
}

fn chest(case: Case) -> Chest {
    let Case {
        feet_first,
        tracheostomy,
        intubated,
        noise_hu,
        lung_hu,
    } = case;
    let (origin, direction) = if feet_first {
        let mut o = ORIGIN;
        o[2] = ORIGIN[2] + SPACING[2] * (DIMS[2] - 1) as f64;
        (o, Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0)))
    } else {
        (ORIGIN, Matrix3::identity())
    };
    let mut voxels = vec![0i16; DIMS.iter().product()];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
        11 + u64::from(feet_first) + 2 * u64::from(tracheostomy) + 4 * u64::from(intubated),
    );
    let noise = Normal::new(0.0, noise_hu).unwrap();
    for k in 0..DIMS[2] {
        for j in 0..DIMS[1] {
            for i in 0..DIMS[0] {
                let v = direction
                    * Vector3::new(i as f64, j as f64, k as f64)
                        .component_mul(&Vector3::from(SPACING));
                let p = Point3::from(origin) + v;
                let here = tissue(&p);
                let around = hu_of(here, lung_hu);
                // The bronchial wall, 1.5 mm of soft tissue, and the lumen's edge blurred over 1.6 mm: in the lung
                // the wall is thinner than a voxel, and the lumen reaches the lung between voxel centres.
                let mut d = airway_distance(&p);
                if tracheostomy {
                    d = d.min(tube_distance(&p, &STOMA));
                }
                let outside_lumen = if d < 1.5 { 40.0 } else { around };
                let t = ((d + 0.8) / 1.6).clamp(0.0, 1.0);
                let hu = if intubated && tube_wall_distance(&p) == 0.0 {
                    100.0
                } else if here == Tissue::Body || here == Tissue::Lung {
                    -1000.0 * (1.0 - t) + outside_lumen * t
                } else {
                    around
                };
                voxels[i + DIMS[0] * (j + DIMS[1] * k)] =
                    (hu + noise.sample(&mut rng)).round().clamp(-1024.0, 3000.0) as i16;
            }
        }
    }
    let ct = CtVolume::new(DIMS, SPACING, origin, direction, Voxels::I16(voxels)).unwrap();
    let grid = VoxelGrid::of(&ct);
    Chest { ct, grid }
}

#[test]
fn the_trachea_is_found_and_grown_without_leaking_into_the_chest() {
    // Noise of 20 HU is a chest CT's at a standard dose; at 8 HU (a smooth kernel, a high dose) the air outside
    // the body reached through the tracheostomy is not broken up by it at any threshold near the air level.
    let healthy = Case::HEALTHY;
    let cases = [
        healthy,
        Case {
            feet_first: true,
            ..healthy
        },
        Case {
            tracheostomy: true,
            ..healthy
        },
        Case {
            tracheostomy: true,
            noise_hu: 8.0,
            ..healthy
        },
        Case {
            lung_hu: -965.0,
            ..healthy
        },
        Case {
            intubated: true,
            ..healthy
        },
    ];
    for case in cases {
        let tracheostomy = case.tracheostomy;
        let Chest { ct, grid } = chest(case);
        let (mask, report) = segmentation::segment_airway(
            &ct,
            &SegmentationOptions::default(),
            &carina_core::progress::Progress::none(),
        )
        .unwrap();
        let trachea = report.trachea.as_ref().expect("found without a seed");
        let seed = Point3::from(trachea.position_mm);
        eprintln!(
            "{case:?}: seed {seed:?}, {:.1} mm across, air {} HU, {} candidates, lung beside \
             {:?}\n{}",
            trachea.diameter_mm,
            trachea.air_level_hu,
            trachea.candidates,
            trachea.lung_beside_mm2,
            report.choices.join("\n")
        );
        // In the trachea, above the carina: not the couch's channel (longer, centred), not the oesophagus.
        assert!(airway_distance(&seed) < 0.0 && seed.z > -125.0, "{seed:?}");
        // Its width, 18 mm, for the wave-front test: in an intubated patient the search sees the tube's lumen
        // (or the ring of air around it), and the section through the seed in the first region is what shows it.
        let growth = report.growth.as_ref().unwrap();
        assert!((growth.trachea_mm - 18.0).abs() < 3.5, "{growth:?}");
        assert_eq!(
            (trachea.diameter_mm - 18.0).abs() >= 3.5,
            case.intubated,
            "{}",
            trachea.diameter_mm
        );
        assert!(trachea.candidates >= 3, "{}", trachea.candidates);
        // Emphysema leaves too little lung in the parenchyma's range: the aerated area is what shows the chest.
        let parenchyma = trachea.lung_beside_mm2[0].min(trachea.lung_beside_mm2[1]);
        let emphysema = case.lung_hu < -950.0;
        assert_eq!(
            parenchyma < SegmentationOptions::default().seed.lung_beside_mm2,
            emphysema,
            "{:?}",
            trachea.lung_beside_mm2
        );

        let (mut both, mut truth, mut wrong) = (0usize, 0usize, Vec::new());
        for n in 0..mask.inside.len() {
            let p = Point3::from(grid.position(n));
            let d = airway_distance(&p);
            let lumen = d < 0.0 && !(case.intubated && tube_wall_distance(&p) == 0.0);
            truth += usize::from(lumen);
            if mask.inside[n] {
                if lumen {
                    both += 1;
                }
                // Within the blur of the true surface is the edge's business; beyond it nothing may be taken but
                // the tracheostomy's channel, which is air joined to the trachea (the way a bronchoscope goes
                // in), up to the skin.
                let stoma = tracheostomy
                    && tube_distance(&p, &STOMA) < 1.0
                    && in_ellipse(p.x, p.y, 150.0, 105.0);
                if d > 1.0 && !stoma {
                    wrong.push((tissue(&p), grid.coords(n)));
                }
            }
        }
        let dice = 2.0 * both as f64 / (truth + mask.count()) as f64;
        eprintln!(
            "Dice {dice:.4} (mask {}, truth {truth}, both {both}), {} leaks undone, {} voxels beyond 1 mm of the \
             lumen",
            mask.count(),
            report.leaks_undone,
            wrong.len()
        );
        assert!(
            wrong.is_empty(),
            "{} voxels taken away from the airway, e.g. {:?}",
            wrong.len(),
            &wrong[..wrong.len().min(5)]
        );
        // Measured: 0.997 (0.936 with a tracheostomy, the trachea above the stoma lost); twice those errors.
        let least = if tracheostomy { 0.87 } else { 0.994 };
        assert!(dice >= least, "Dice {dice}");
        // The lumen touches the lung through walls thinner than a voxel: the leaks were met and undone.
        assert!(report.leaks_undone > 0);
        // Through the tracheostomy the first region ran out into the air outside, which was barred.
        assert_eq!(growth.outside_air_voxels > 0, tracheostomy, "{growth:?}");
        // Every lobar bronchus is reached to its end.
        for &(_, tip, r) in &AIRWAY[3..] {
            let near_tip = (0..mask.inside.len())
                .filter(|&m| mask.inside[m] && (grid.position(m) - Vector3::from(tip)).norm() < r)
                .count();
            assert!(
                near_tip > 0,
                "nothing taken within {r} mm of the tip {tip:?}"
            );
        }
    }
}

/// Stages 1–4 on the chest, healthy and intubated: its seven branches, the carina and the two lobar divisions
/// where they are, a watertight mesh on the true surface.
#[test]
fn the_whole_path_on_the_chest_gives_its_tree() {
    for case in [
        Case::HEALTHY,
        Case {
            intubated: true,
            ..Case::HEALTHY
        },
    ] {
        whole_path(case);
    }
}

fn whole_path(case: Case) {
    use carina_core::airway_model::{analyse, AirwayInput, AirwayOptions};
    let Chest { ct, .. } = chest(case);
    let a = analyse(
        AirwayInput::Ct(&ct),
        &AirwayOptions::default(),
        &carina_core::progress::Progress::none(),
    )
    .unwrap();
    let s = &a.skeleton_report;
    let truth = [
        ([0.0, -25.0, -130.0], 0),
        ([45.0, -20.0, -170.0], 1),
        ([-40.0, -20.0, -160.0], 1),
    ];
    eprintln!(
        "{case:?}: {} branches, {:.0} mm; bifurcations {:?}; mesh {:?}",
        s.branches,
        s.total_length_mm,
        s.bifurcations
            .iter()
            .map(|b| (b.position, b.generation))
            .collect::<Vec<_>>(),
        a.mesh_report.topology
    );
    let distances: Vec<f64> = a
        .mesh
        .vertices
        .iter()
        .map(|v| {
            let d = airway_distance(v).abs();
            // The tube's plastic is not airway: its surfaces are the mask's too.
            if case.intubated {
                d.min(tube_wall_distance(v))
            } else {
                d
            }
        })
        .collect();
    let mean = distances.iter().sum::<f64>() / distances.len() as f64;
    eprintln!("mesh to the true surface: mean {mean:.3} mm");
    assert_eq!(s.branches, AIRWAY.len());
    assert_eq!(s.bifurcations.len(), truth.len());
    for (at, generation) in truth {
        let found = s.bifurcations.iter().any(|b| {
            b.generation == generation
                && (Vector3::from(b.position) - Vector3::from(at)).norm() < 1.0
        });
        // Measured within 0.5 mm.
        assert!(
            found,
            "no bifurcation of generation {generation} within 1 mm of {at:?}"
        );
    }
    let carina = a.skeleton.carina.map(|n| a.skeleton.nodes[n].position);
    assert!(
        carina.is_some_and(|c| (Vector3::from(c) - Vector3::from(truth[0].0)).norm() < 1.0),
        "{carina:?}"
    );
    // The centrelines' length, less the lumen's radius at each of the four open ends (the skeleton stops a
    // radius short of a rounded tip).
    let centrelines: f64 = AIRWAY
        .iter()
        .map(|&(a, b, _)| (Vector3::from(b) - Vector3::from(a)).norm())
        .sum::<f64>()
        - 10.0;
    let tips: f64 = AIRWAY[3..].iter().map(|t| t.2).sum();
    let expected = centrelines - tips;
    assert!(
        (s.total_length_mm - expected).abs() < 0.03 * expected,
        "{} mm against {expected} mm",
        s.total_length_mm
    );
    let t = &a.mesh_report.topology;
    assert!(t.watertight && t.manifold && t.components == 1, "{t:?}");
    // Measured 0.06–0.09 mm.
    assert!(mean <= 0.18, "mean distance {mean} mm");
}
