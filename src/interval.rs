//! Uncertainty of a success rate: 30 held-out episodes measure a rate only to within about
//! ±0.1, so every rate the checker reports carries its 95% Wilson score interval.

/// The normal quantile for a two-sided 95% interval.
const Z95: f64 = 1.959_963_984_540_054;

/// The 95% Wilson score interval `[lo, hi]` of `successes` out of `trials`. Unlike the
/// normal approximation it stays inside [0, 1] and is not zero-width at 0 or 1 successes,
/// which is where a clone and a no-op sit. No trials: `[0, 1]` (nothing is known).
pub fn wilson95(successes: usize, trials: usize) -> [f64; 2] {
    if trials == 0 {
        return [0.0, 1.0];
    }
    let (k, n, z2) = (successes.min(trials) as f64, trials as f64, Z95 * Z95);
    let p = k / n;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = Z95 / denom * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    // At k = 0 or k = n the exact bound is 0 or 1; rounding must not move it off.
    let lo = if successes == 0 { 0.0 } else { (centre - half).max(0.0) };
    let hi = if successes >= trials { 1.0 } else { (centre + half).min(1.0) };
    [lo, hi]
}

/// Successes out of episodes for a rate measured on `episodes` episodes (rates here are
/// always a count over the episodes, so rounding recovers the count exactly).
pub fn successes(rate: f64, episodes: usize) -> usize {
    (rate * episodes as f64).round() as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).abs() < 5e-5 && (a[1] - b[1]).abs() < 5e-5
    }

    #[test]
    fn matches_published_wilson_intervals() {
        // Reference values computed independently from Wilson's closed form (in Python).
        assert!(close(wilson95(28, 30), [0.7868, 0.9815]), "{:?}", wilson95(28, 30));
        assert!(close(wilson95(30, 30), [0.8865, 1.0]), "{:?}", wilson95(30, 30));
        assert!(close(wilson95(0, 30), [0.0, 0.1135]), "{:?}", wilson95(0, 30));
        assert!(close(wilson95(1, 30), [0.0059, 0.1667]), "{:?}", wilson95(1, 30));
        assert!(close(wilson95(5, 10), [0.2366, 0.7634]), "{:?}", wilson95(5, 10));
    }

    #[test]
    fn more_episodes_narrow_the_interval_and_bounds_stay_in_range() {
        let narrow = wilson95(140, 150);
        let wide = wilson95(28, 30);
        assert!(narrow[1] - narrow[0] < wide[1] - wide[0]);
        for n in 1..40 {
            for k in 0..=n {
                let [lo, hi] = wilson95(k, n);
                let p = k as f64 / n as f64;
                assert!((0.0..=p).contains(&lo) && (p..=1.0).contains(&hi), "{k}/{n}: [{lo}, {hi}]");
            }
        }
        assert_eq!(wilson95(0, 0), [0.0, 1.0]);
        assert_eq!(successes(0.9333333333333333, 30), 28);
    }
}
