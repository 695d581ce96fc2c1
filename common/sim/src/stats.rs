//! Mean and 95 % confidence interval over seeds: Student-t based, from the sample standard
//! deviation (n - 1 in the denominator), `mean ± t(0.975, n - 1) · s / √n`.
//! One seed gives a zero-width interval (there is nothing to estimate a spread from).

/// Two-sided 95 % quantile of Student's t, `t(0.975, df)`, for `df >= 1`.
/// Exact table values up to 30 degrees of freedom, the Cornish-Fisher expansion beyond
/// (error below 1e-4 there), 1.959964 in the limit.
pub fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706205, 4.302653, 3.182446, 2.776445, 2.570582, 2.446912, 2.364624, 2.306004, 2.262157, 2.228139, 2.200985, 2.178813, 2.160369,
        2.144787, 2.131450, 2.119905, 2.109816, 2.100922, 2.093024, 2.085963, 2.079614, 2.073873, 2.068658, 2.063899, 2.059539, 2.055529,
        2.051831, 2.048407, 2.045230, 2.042272,
    ];
    assert!(df >= 1, "t quantile needs at least one degree of freedom");
    if df <= 30 {
        return T[df - 1];
    }
    let z: f64 = 1.959964;
    let n = df as f64;
    let (z3, z5, z7) = (z.powi(3), z.powi(5), z.powi(7));
    z + (z3 + z) / (4.0 * n)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * n * n)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * n * n * n)
}

/// Mean of a sample with its 95 % t-interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeanCi {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (0 for one value).
    pub std: f64,
    pub lo: f64,
    pub hi: f64,
}

/// Mean and 95 % t-interval of the finite values of `v`; `None` when there are none.
pub fn mean_ci95(v: &[f64]) -> Option<MeanCi> {
    let x: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let n = x.len();
    if n == 0 {
        return None;
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Some(MeanCi { n, mean, std: 0.0, lo: mean, hi: mean });
    }
    let var = x.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt();
    let h = t975(n - 1) * std / (n as f64).sqrt();
    Some(MeanCi { n, mean, std, lo: mean - h, hi: mean + h })
}
