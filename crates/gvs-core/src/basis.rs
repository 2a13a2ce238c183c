//! Strain bases and quadrature on the normalised rope coordinate `X ∈ [0, 1]`.
//!
//! The rope strain is `ξ(X) = Φ(X) q + ξ*` with `Φ(X)` of shape `(6, n)`. Every basis column acts
//! on exactly one strain row (torsion, bend-y, bend-z, stretch, shear-y, shear-z, in the [ω; v]
//! order of [`crate::lie`]), so a column is stored as `(row, degree)` and `Φ(X)` is evaluated as
//! one number per column. Angular rows carry the factor `1/L` (so angular coordinates are
//! "curvature × L", dimensionless), translational rows are plain strains (SoRoSim's `Phi_scale`).

use crate::error::{Error, Result};

/// Names of the six strain rows, in [ω; v] order.
pub const STRAIN_NAMES: [&str; 6] = ["torsion", "bend_y", "bend_z", "stretch", "shear_y", "shear_z"];

/// The row of `Φ` a strain name refers to.
pub fn strain_row(name: &str) -> Result<usize> {
    STRAIN_NAMES.iter().position(|&s| s == name).ok_or_else(|| {
        Error::InvalidModel(format!(
            "rope.strains: expected names among {STRAIN_NAMES:?}, got {name:?}"
        ))
    })
}

/// One column of the strain basis: Legendre polynomial `P_degree(2X − 1)` in strain row `row`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BasisColumn {
    /// Strain row (0..6).
    pub row: usize,
    /// Legendre degree.
    pub degree: usize,
}

/// The contiguous run of basis columns that act on one strain row.
#[derive(Debug, Clone, PartialEq)]
pub struct StrainGroup {
    /// Strain row (0..6).
    pub row: usize,
    /// Its columns (rope coordinate indices).
    pub cols: std::ops::Range<usize>,
}

/// A Legendre strain basis: all columns of the first strain, then the second, ... (SoRoSim order).
#[derive(Debug, Clone, PartialEq)]
pub struct LegendreBasis {
    /// The columns, in generalised-coordinate order.
    pub columns: Vec<BasisColumn>,
    /// The columns grouped by strain row, in the same order (one group per active strain).
    pub groups: Vec<StrainGroup>,
    /// Rope length `L` \[m\], for the `1/L` scaling of the angular rows.
    pub length: f64,
    max_degree: usize,
}

impl LegendreBasis {
    /// Degrees `0..=order[i]` for strain row `rows[i]`.
    pub fn new(rows: &[usize], orders: &[usize], length: f64) -> Self {
        let mut columns = Vec::new();
        let mut groups = Vec::new();
        for (&row, &order) in rows.iter().zip(orders) {
            let start = columns.len();
            columns.extend((0..=order).map(|degree| BasisColumn { row, degree }));
            groups.push(StrainGroup { row, cols: start..columns.len() });
        }
        let max_degree = orders.iter().copied().max().unwrap_or(0);
        LegendreBasis { columns, groups, length, max_degree }
    }

    /// Number of columns (rope degrees of freedom).
    pub fn dof(&self) -> usize {
        self.columns.len()
    }

    /// `Φ(X)` as one value per column (the entry in that column's strain row), scaling included.
    pub fn eval(&self, x: f64) -> Vec<f64> {
        let p = legendre(self.max_degree, 2.0 * x - 1.0);
        self.columns
            .iter()
            .map(|c| if c.row < 3 { p[c.degree] / self.length } else { p[c.degree] })
            .collect()
    }
}

/// `[P_0(x), …, P_n(x)]` by the three-term recurrence
/// `P_{k+1} = ((2k + 1) x P_k − k P_{k−1}) / (k + 1)`.
pub fn legendre(n: usize, x: f64) -> Vec<f64> {
    let mut p = vec![1.0; n + 1];
    if n >= 1 {
        p[1] = x;
    }
    for k in 1..n {
        p[k + 1] = ((2 * k + 1) as f64 * x * p[k] - k as f64 * p[k - 1]) / (k + 1) as f64;
    }
    p
}

/// Gauss–Legendre nodes and weights on `[0, 1]` (`n` points, exact for degree `2n − 1`).
/// Newton iteration on `P_n` from Chebyshev-like initial guesses; nodes ascending.
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut nodes = vec![0.0; n];
    let mut weights = vec![0.0; n];
    for i in 0..n {
        // i-th root of P_n on [-1, 1], counted from the top.
        let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let p = legendre(n, x);
            // P_n'(x) = n (x P_n − P_{n−1}) / (x² − 1)
            dp = n as f64 * (x * p[n] - p[n - 1]) / (x * x - 1.0);
            let dx = p[n] / dp;
            x -= dx;
            if dx.abs() < 1e-16 {
                break;
            }
        }
        let w = 2.0 / ((1.0 - x * x) * dp * dp);
        // Map [-1, 1] → [0, 1], ascending.
        nodes[n - 1 - i] = 0.5 * (x + 1.0);
        weights[n - 1 - i] = 0.5 * w;
    }
    (nodes, weights)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        for n in [1, 2, 5, 12, 24] {
            let (x, w) = gauss_legendre(n);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-14);
            assert!(x.windows(2).all(|p| p[0] < p[1]));
            for deg in 0..2 * n {
                let integral: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(deg as i32)).sum();
                let exact = 1.0 / (deg as f64 + 1.0);
                assert!((integral - exact).abs() < 1e-13, "n={n} deg={deg}: {integral} vs {exact}");
            }
        }
    }

    #[test]
    fn legendre_polynomials_are_orthogonal() {
        let (x, w) = gauss_legendre(12);
        for i in 0..9 {
            for j in 0..9 {
                let s: f64 = x
                    .iter()
                    .zip(&w)
                    .map(|(&x, w)| w * legendre(8, 2.0 * x - 1.0)[i] * legendre(8, 2.0 * x - 1.0)[j])
                    .sum();
                let exact = if i == j { 1.0 / (2 * i + 1) as f64 } else { 0.0 };
                assert!((s - exact).abs() < 1e-13);
            }
        }
    }

    #[test]
    fn basis_columns_are_grouped_by_strain_and_scaled() {
        let b = LegendreBasis::new(&[1, 2], &[8, 8], 2.0);
        assert_eq!(b.dof(), 18);
        assert_eq!(b.columns[0], BasisColumn { row: 1, degree: 0 });
        assert_eq!(b.columns[9], BasisColumn { row: 2, degree: 0 });
        let phi = b.eval(1.0);
        assert!((phi[8] - 0.5).abs() < 1e-15); // P_8(1) / L
        let shear = LegendreBasis::new(&[4], &[1], 2.0);
        assert!((shear.eval(0.0)[1] + 1.0).abs() < 1e-15); // P_1(-1), no 1/L
    }
}
