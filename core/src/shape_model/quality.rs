//! The standard measures of a shape model (Styner et al., IPMI 2003; as ShapeWorks and scalismo compute them):
//! compactness C(m) = Σ_{k≤m} λ_k (here also as a share of the total), generalisation G(m) = the mean error of
//! reconstructing each training shape from a model built without it, and specificity S(m) = the mean distance
//! from random model instances (b_k ~ N(0, λ_k)) to the nearest training shape. Each distance is a closure so
//! that the same measures run on the control points and on the surfaces (ShapeWorks issue #2212: the points
//! alone flatter the model).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::active_shape_model::ShapeModel;

/// Cumulative share of the variance in the first m modes, m = 1, 2, …
pub fn compactness(model: &ShapeModel) -> Vec<f64> {
    let mut acc = 0.0;
    model
        .explained()
        .iter()
        .map(|e| {
            acc += e;
            acc
        })
        .collect()
}

/// G(m): for each training shape i, `error(i, reconstruction)` where the reconstruction comes from a model of
/// the others with `m` modes; their mean.
pub fn generalisation(
    shapes: &[Vec<f64>],
    m: usize,
    mut error: impl FnMut(usize, &[f64]) -> f64,
) -> Option<f64> {
    if shapes.len() < 3 {
        return None;
    }
    let mut total = 0.0;
    for i in 0..shapes.len() {
        let others: Vec<Vec<f64>> = shapes
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, s)| s.clone())
            .collect();
        let model = ShapeModel::fit(&others).ok()?;
        let b = model.project(&shapes[i], m);
        total += error(i, &model.reconstruct(&b));
    }
    Some(total / shapes.len() as f64)
}

/// S(m) over `samples` random instances (seeded): `distance(instance, training shape j)` minimised over j; the mean.
pub fn specificity(
    model: &ShapeModel,
    shapes: usize,
    m: usize,
    samples: usize,
    seed: u64,
    mut distance: impl FnMut(&[f64], usize) -> f64,
) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut total = 0.0;
    for _ in 0..samples {
        let b: Vec<f64> = model
            .variances
            .iter()
            .take(m)
            .map(|&v| Normal::new(0.0, v.sqrt()).map_or(0.0, |n| n.sample(&mut rng)))
            .collect();
        let instance = model.reconstruct(&b);
        total += (0..shapes)
            .map(|j| distance(&instance, j))
            .fold(f64::INFINITY, f64::min);
    }
    total / samples.max(1) as f64
}
