//! Welch's unequal-variance t-test (two-sided), with the Student t distribution through the
//! regularised incomplete beta function.

/// Result of comparing sample a against sample b.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WelchResult {
    /// Welch's t statistic of `mean(a) - mean(b)`: ±inf with no spread and different means,
    /// NaN where `p_value` is.
    pub t: f64,
    /// Welch–Satterthwaite degrees of freedom; NaN where `p_value` is.
    pub df: f64,
    /// Two-sided p-value; NaN when undefined (fewer than two samples on a side, or both
    /// variances zero with equal means).
    pub p_value: f64,
    /// `mean(a) - mean(b)`.
    pub mean_diff: f64,
}

/// Mean and sample standard deviation (n - 1).
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    if x.len() < 2 {
        return (m, 0.0);
    }
    let v = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, v.sqrt())
}

/// Welch's unequal-variances t-test of `a` against `b` (two-sided).
pub fn welch(a: &[f64], b: &[f64]) -> WelchResult {
    let (ma, sa) = mean_std(a);
    let (mb, sb) = mean_std(b);
    let diff = ma - mb;
    let nan = WelchResult {
        t: f64::NAN,
        df: f64::NAN,
        p_value: f64::NAN,
        mean_diff: diff,
    };
    if a.len() < 2 || b.len() < 2 {
        return nan;
    }
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let (va, vb) = (sa * sa / na, sb * sb / nb);
    let se2 = va + vb;
    if se2 == 0.0 {
        // No spread at all: the means either differ for certain or not at all.
        return if diff == 0.0 {
            nan
        } else {
            WelchResult {
                t: diff.signum() * f64::INFINITY,
                df: na + nb - 2.0,
                p_value: 0.0,
                mean_diff: diff,
            }
        };
    }
    let t = diff / se2.sqrt();
    let df = se2 * se2 / (va * va / (na - 1.0) + vb * vb / (nb - 1.0));
    let p = inc_beta(df / 2.0, 0.5, df / (df + t * t));
    WelchResult {
        t,
        df,
        p_value: p.clamp(0.0, 1.0),
        mean_diff: diff,
    }
}

fn ln_gamma(x: f64) -> f64 {
    // Lanczos approximation (g = 7, n = 9).
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised incomplete beta I_x(a, b).
pub fn inc_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

/// Continued fraction of the incomplete beta (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..300 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-14 {
            break;
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_scipy() {
        // scipy.stats.ttest_ind(a, b, equal_var=False)
        let a = [
            27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0, 21.7,
            21.4,
        ];
        let b = [
            27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9, 20.5,
            24.4,
        ];
        let r = welch(&a, &b);
        assert!((r.t - -2.46).abs() < 0.01, "{r:?}");
        assert!((r.df - 24.99).abs() < 0.05, "{r:?}");
        assert!((r.p_value - 0.021).abs() < 0.001, "{r:?}");
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        assert!(welch(&[1.0], &[2.0, 3.0]).p_value.is_nan());
        assert_eq!(welch(&[1.0, 1.0], &[2.0, 2.0]).p_value, 0.0);
        assert!(welch(&[1.0, 1.0], &[1.0, 1.0]).p_value.is_nan());
        assert!((inc_beta(1.0, 1.0, 0.3) - 0.3).abs() < 1e-12);
    }
}
