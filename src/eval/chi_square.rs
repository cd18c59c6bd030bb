//! The chi-square distribution, exactly: `P(χ²ₖ ≤ x) = P(k/2, x/2)` with `P(a, x)` the
//! regularised lower incomplete gamma function, and its inverse by safeguarded Newton steps.

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, n = 9: relative error below 1e-15).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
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
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + G + 0.5;
    let series = C[1..]
        .iter()
        .enumerate()
        .fold(C[0], |acc, (i, c)| acc + c / (x + i as f64 + 1.0));
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + series.ln()
}

/// The regularised lower incomplete gamma function `P(a, x) = γ(a, x) / Γ(a)` (`a > 0`,
/// `x ≥ 0`): the series `e⁻ˣ xᵃ Σ xⁿ / Γ(a + n + 1)` below `x = a + 1`, Lentz's continued
/// fraction for `1 − P` above.
pub fn regularized_lower_gamma(a: f64, x: f64) -> f64 {
    gamma_p_q(a, x).0
}

/// `(P(a, x), Q(a, x) = 1 − P(a, x))`, each computed where it does not cancel.
fn gamma_p_q(a: f64, x: f64) -> (f64, f64) {
    if x <= 0.0 {
        return (0.0, 1.0);
    }
    let log_prefactor = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        let (mut term, mut sum, mut n) = (1.0 / a, 1.0 / a, a);
        for _ in 0..10_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        let p = (sum.ln() + log_prefactor).exp().min(1.0);
        (p, 1.0 - p)
    } else {
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        let q = (log_prefactor.exp() * h).min(1.0);
        (1.0 - q, q)
    }
}

/// `P(χ²ₖ ≤ x)`.
pub fn chi_square_cdf(x: f64, k: f64) -> f64 {
    regularized_lower_gamma(0.5 * k, 0.5 * x)
}

/// The `p`-quantile of the chi-square distribution with `k > 0` degrees of freedom: the `x`
/// with `P(k/2, x/2) = p`, to about 1e-12 relative (`p` in (0, 1); 0 and ∞ at the ends).
///
/// ```
/// use tether::eval::chi_square_quantile;
/// // The 99.9 % gate of a 3-dof innovation.
/// assert!((chi_square_quantile(0.999, 3.0) - 16.266236).abs() < 1e-6);
/// ```
pub fn chi_square_quantile(p: f64, k: f64) -> f64 {
    if p <= 0.0 {
        return 0.0;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    // Start from Wilson–Hilferty, keep a bracket, and take Newton steps on the CDF
    // (density `x^{k/2−1} e^{−x/2} / (2^{k/2} Γ(k/2))`), bisecting when a step leaves it.
    let z = super::standard_normal_quantile(p);
    let a = 2.0 / (9.0 * k);
    let mut x = (k * (1.0 - a + z * a.sqrt()).powi(3)).max(1e-12);
    let (mut lo, mut hi) = (0.0, f64::INFINITY);
    let half_k = 0.5 * k;
    let log_norm = half_k * std::f64::consts::LN_2 + ln_gamma(half_k);
    // Above the median the upper tail is matched, so that p near 1 does not cancel.
    let upper = p > 0.5;
    for _ in 0..200 {
        let (lower_tail, upper_tail) = gamma_p_q(half_k, 0.5 * x);
        let f = if upper {
            (1.0 - p) - upper_tail
        } else {
            lower_tail - p
        };
        if f < 0.0 {
            lo = x;
        } else {
            hi = x;
        }
        let density = ((half_k - 1.0) * x.ln() - 0.5 * x - log_norm).exp();
        let mut next = x - f / density;
        if !(next > lo && next < hi && next.is_finite()) {
            next = if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                2.0 * x.max(1.0)
            };
        }
        if (next - x).abs() <= 1e-14 * x {
            return next;
        }
        x = next;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_published_tables() {
        // (p, k, x) from the standard chi-square table (NIST/SEMATECH e-Handbook 1.3.6.7.4).
        for (p, k, x) in [
            (0.95, 1.0, 3.841459),
            (0.5, 1.0, 0.454936),
            (0.99, 2.0, 9.210340),
            (0.975, 3.0, 9.348404),
            (0.025, 3.0, 0.215795),
            (0.999, 3.0, 16.266236),
            (0.999, 6.0, 22.457744),
            (0.05, 10.0, 3.940299),
            (0.975, 90.0, 118.135907),
            (0.9, 100.0, 118.498),
        ] {
            let q = chi_square_quantile(p, k);
            assert!((q - x).abs() < 1e-5 * x.max(1.0), "p={p} k={k}: {q} vs {x}");
            assert!((chi_square_cdf(q, k) - p).abs() < 1e-12, "p={p} k={k}");
        }
    }

    #[test]
    fn two_degrees_of_freedom_have_a_closed_form() {
        for p in [1e-6f64, 0.01, 0.3, 0.5, 0.9, 0.999, 1.0 - 1e-9] {
            let exact = -2.0 * (1.0 - p).ln();
            let q = chi_square_quantile(p, 2.0);
            assert!(
                (q - exact).abs() < 1e-10 * exact.max(1.0),
                "{p}: {q} vs {exact}"
            );
        }
    }

    #[test]
    fn ln_gamma_matches_factorials_and_the_half_integer() {
        for (n, f) in [(1.0, 1.0), (5.0, 24.0), (11.0, 3628800.0)] {
            assert!((ln_gamma(n) - f64::ln(f)).abs() < 1e-12);
        }
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-14);
    }
}
