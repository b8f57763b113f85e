//! How far the people reviewing a tracked video agree: on the roll they set (the Bland–Altman mean difference
//! and 95 % limits of agreement, differences wrapped to ±180° so that 179° and −179° are 2° apart), and on
//! accepting or rejecting a field (Cohen's κ for two raters, Fleiss' κ for more). Each κ is chance-corrected
//! agreement: 1 when raters always agree, 0 when they agree as often as their own base rates would by chance.

use crate::registration::wrap_degrees;

/// The spread of paired roll differences a − b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollAgreement {
    pub pairs: usize,
    pub mean_deg: f64,
    pub sd_deg: f64,
    /// mean − 1.96 sd and mean + 1.96 sd: where 95 % of differences are expected.
    pub lower_deg: f64,
    pub upper_deg: f64,
}

/// Bland–Altman agreement of the pairs (a, b); `None` for fewer than two pairs or any non-finite angle.
pub fn roll_agreement(pairs: &[(f64, f64)]) -> Option<RollAgreement> {
    if pairs.len() < 2 || pairs.iter().any(|(a, b)| !a.is_finite() || !b.is_finite()) {
        return None;
    }
    let differences: Vec<f64> = pairs.iter().map(|(a, b)| wrap_degrees(a - b)).collect();
    let n = differences.len() as f64;
    let mean = differences.iter().sum::<f64>() / n;
    let variance = differences.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let sd = variance.sqrt();
    Some(RollAgreement {
        pairs: differences.len(),
        mean_deg: mean,
        sd_deg: sd,
        lower_deg: mean - 1.96 * sd,
        upper_deg: mean + 1.96 * sd,
    })
}

/// Cohen's κ of two raters' categories (indices below `categories`) for the same items, in the same order.
/// `None` when there are no items, the lists differ in length, an index is out of range, or chance agreement is
/// certain (both raters always chose one same category), where κ is undefined.
pub fn cohen_kappa(a: &[usize], b: &[usize], categories: usize) -> Option<f64> {
    if a.is_empty() || a.len() != b.len() || a.iter().chain(b).any(|&k| k >= categories) {
        return None;
    }
    let n = a.len() as f64;
    let observed = a.iter().zip(b).filter(|(x, y)| x == y).count() as f64 / n;
    let share =
        |ratings: &[usize], k: usize| ratings.iter().filter(|&&r| r == k).count() as f64 / n;
    let chance: f64 = (0..categories).map(|k| share(a, k) * share(b, k)).sum();
    if (1.0 - chance).abs() < 1e-12 {
        return None;
    }
    Some((observed - chance) / (1.0 - chance))
}

/// Fleiss' κ from `counts[item][category]`: how many raters put each item in each category. Every item must
/// have been rated by the same number of raters, two or more; `None` otherwise, or where κ is undefined.
pub fn fleiss_kappa(counts: &[Vec<usize>]) -> Option<f64> {
    let first = counts.first()?;
    let raters: usize = first.iter().sum();
    let categories = first.len();
    if raters < 2
        || counts
            .iter()
            .any(|row| row.len() != categories || row.iter().sum::<usize>() != raters)
    {
        return None;
    }
    let n = raters as f64;
    let items = counts.len() as f64;
    let agreement_of = |row: &Vec<usize>| {
        let pairs: usize = row.iter().map(|&c| c * c).sum();
        (pairs as f64 - n) / (n * (n - 1.0))
    };
    let observed = counts.iter().map(agreement_of).sum::<f64>() / items;
    let chance: f64 = (0..categories)
        .map(|k| {
            let share = counts.iter().map(|row| row[k]).sum::<usize>() as f64 / (items * n);
            share * share
        })
        .sum();
    if (1.0 - chance).abs() < 1e-12 {
        return None;
    }
    Some((observed - chance) / (1.0 - chance))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roll_limits_are_bland_and_altmans() {
        // Differences 1, 3, 5: mean 3, sample sd 2.
        let agreement = roll_agreement(&[(11.0, 10.0), (13.0, 10.0), (15.0, 10.0)]).unwrap();
        assert_eq!(agreement.pairs, 3);
        assert!((agreement.mean_deg - 3.0).abs() < 1e-12);
        assert!((agreement.sd_deg - 2.0).abs() < 1e-12);
        assert!((agreement.lower_deg - (3.0 - 3.92)).abs() < 1e-12);
        assert!((agreement.upper_deg - (3.0 + 3.92)).abs() < 1e-12);
        // Across ±180°: 179° against −179° is −2°, not 358°.
        let across = roll_agreement(&[(179.0, -179.0), (-179.0, 179.0)]).unwrap();
        assert!(across.mean_deg.abs() < 1e-12);
        assert!((across.sd_deg - 8f64.sqrt()).abs() < 1e-12);
        assert!(roll_agreement(&[(1.0, 2.0)]).is_none());
        assert!(roll_agreement(&[(1.0, 2.0), (f64::NAN, 0.0)]).is_none());
    }

    #[test]
    fn cohens_kappa_of_the_textbook_table() {
        // 50 items: both yes 20, only the first yes 5, only the second yes 10, both no 15 → p_o = 0.7,
        // p_e = 0.5, κ = 0.4.
        let mut a = Vec::new();
        let mut b = Vec::new();
        for (x, y, count) in [(0, 0, 20), (0, 1, 5), (1, 0, 10), (1, 1, 15)] {
            a.extend(std::iter::repeat_n(x, count));
            b.extend(std::iter::repeat_n(y, count));
        }
        assert!((cohen_kappa(&a, &b, 2).unwrap() - 0.4).abs() < 1e-12);
        assert!((cohen_kappa(&a, &a, 2).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(
            cohen_kappa(&[0, 0], &[0, 0], 2),
            None,
            "undefined when chance agreement is certain"
        );
        assert_eq!(cohen_kappa(&[0], &[0, 1], 2), None);
        assert_eq!(cohen_kappa(&[2], &[0], 2), None);
    }

    #[test]
    fn fleiss_kappa_of_the_textbook_table() {
        // Fleiss (1971)'s worked example as usually reproduced: 10 items, 14 raters, 5 categories:
        // P̄ = 0.378, P̄e = 0.213, κ = 0.210.
        let counts = vec![
            vec![0, 0, 0, 0, 14],
            vec![0, 2, 6, 4, 2],
            vec![0, 0, 3, 5, 6],
            vec![0, 3, 9, 2, 0],
            vec![2, 2, 8, 1, 1],
            vec![7, 7, 0, 0, 0],
            vec![3, 2, 6, 3, 0],
            vec![2, 5, 3, 2, 2],
            vec![6, 5, 2, 1, 0],
            vec![0, 2, 2, 3, 7],
        ];
        let kappa = fleiss_kappa(&counts).unwrap();
        assert!((kappa - 0.210).abs() < 5e-4, "{kappa}");
        // Two raters: Fleiss' κ is close to, but not the same as, Cohen's (it pools the base rates).
        let two = vec![vec![2, 0], vec![0, 2], vec![1, 1], vec![2, 0]];
        let pooled = fleiss_kappa(&two).unwrap();
        // p_o = (1 + 1 + 0 + 1) / 4 = 0.75; shares 5/8 and 3/8 → p_e = 34/64; κ = (0.75 − 0.53125)/0.46875.
        assert!((pooled - (0.75 - 34.0 / 64.0) / (1.0 - 34.0 / 64.0)).abs() < 1e-12);
        assert_eq!(
            fleiss_kappa(&[vec![2, 0], vec![1, 0]]),
            None,
            "raters per item differ"
        );
        assert_eq!(fleiss_kappa(&[vec![1, 0]]), None, "one rater");
        assert_eq!(fleiss_kappa(&[]), None);
    }
}
