//! Small dense linear algebra on the stack, for task dimensions up to 6. Everything here works on
//! fixed-size arrays so the solvers never allocate. Index loops read like the textbook
//! formulas, so clippy's iterator suggestion is switched off here.
#![allow(clippy::needless_range_loop)]

/// Jacobian column: `[vx vy vz wx wy wz]` for one joint.
pub(crate) type Col = [f64; 6];

/// Which task rows a solve uses: all six, the three translation rows (wrist mode), or the
/// three rotation rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Rows {
    pub start: usize,
    pub len: usize,
}

impl Rows {
    pub const ALL: Rows = Rows { start: 0, len: 6 };
    pub const LINEAR: Rows = Rows { start: 0, len: 3 };
    pub const ANGULAR: Rows = Rows { start: 3, len: 3 };
}

/// A Cholesky factor `L` of an `m x m` symmetric positive definite matrix (`m <= 6`), with the
/// reciprocals of its diagonal (a solve multiplies instead of dividing: a step of the velocity IK
/// solves with one factor 3 + n times).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cholesky {
    l: [[f64; 6]; 6],
    inv_diag: [f64; 6],
    m: usize,
}

impl Cholesky {
    /// Factors `a` (only the lower triangle is read). `None` when `a` is not positive definite
    /// to working precision.
    pub fn factor(a: &[[f64; 6]; 6], m: usize) -> Option<Self> {
        let mut l = [[0.0; 6]; 6];
        let mut inv_diag = [0.0; 6];
        for i in 0..m {
            for j in 0..=i {
                let mut s = a[i][j];
                for k in 0..j {
                    s -= l[i][k] * l[j][k];
                }
                if i == j {
                    if s <= 0.0 || !s.is_finite() {
                        return None;
                    }
                    l[i][i] = s.sqrt();
                    inv_diag[i] = 1.0 / l[i][i];
                } else {
                    l[i][j] = s * inv_diag[j];
                }
            }
        }
        Some(Self { l, inv_diag, m })
    }

    /// `prod(diag(L))` = `sqrt(det(A))`.
    pub fn sqrt_det(&self) -> f64 {
        (0..self.m).map(|i| self.l[i][i]).product()
    }

    /// Solves `A x = b` in place (`b` has `m` used entries).
    #[inline]
    pub fn solve(&self, b: &mut [f64; 6]) {
        // The sizes the solvers use get their own copy, with the loops unrolled.
        match self.m {
            6 => self.solve_size(6, b),
            3 => self.solve_size(3, b),
            m => self.solve_size(m, b),
        }
    }

    #[inline(always)]
    fn solve_size(&self, m: usize, b: &mut [f64; 6]) {
        for i in 0..m {
            let mut s = b[i];
            for k in 0..i {
                s -= self.l[i][k] * b[k];
            }
            b[i] = s * self.inv_diag[i];
        }
        for i in (0..m).rev() {
            let mut s = b[i];
            for k in i + 1..m {
                s -= self.l[k][i] * b[k];
            }
            b[i] = s * self.inv_diag[i];
        }
    }
}

/// `A = J_S J_S^T + lambda2 I` over the active columns and the chosen rows.
pub(crate) fn gram(cols: &[Col], active: u64, rows: Rows, lambda2: f64) -> [[f64; 6]; 6] {
    let mut a = [[0.0; 6]; 6];
    for (j, c) in cols.iter().enumerate() {
        if active & (1 << j) == 0 {
            continue;
        }
        let c = &c[rows.start..rows.start + rows.len];
        for r in 0..rows.len {
            let cr = c[r];
            for s in 0..=r {
                a[r][s] += cr * c[s];
            }
        }
    }
    for (r, row) in a.iter_mut().enumerate().take(rows.len) {
        row[r] += lambda2;
    }
    a
}

/// `out = J_S^T (J_S J_S^T + lambda2 I)^-1 rhs`: the (damped) right pseudo-inverse (16) applied to
/// a task vector, over the active columns; inactive joints get 0. Returns `false` (and zeroes
/// `out`) when the system is singular even with the damping.
pub(crate) fn pinv_apply(
    cols: &[Col],
    active: u64,
    rows: Rows,
    lambda2: f64,
    rhs: &[f64; 6],
    out: &mut [f64],
) -> bool {
    let a = gram(cols, active, rows, lambda2);
    let Some(ch) = Cholesky::factor(&a, rows.len) else {
        out.iter_mut().for_each(|x| *x = 0.0);
        return false;
    };
    pinv_apply_factored(cols, active, rows, &ch, rhs, out);
    true
}

/// [`pinv_apply`] with the factor of `J_S J_S^T + lambda2 I` already at hand (one factor serves
/// every pseudo-inverse of a step: (16), the projector of (28) and the correction of (18)).
pub(crate) fn pinv_apply_factored(
    cols: &[Col],
    active: u64,
    rows: Rows,
    ch: &Cholesky,
    rhs: &[f64; 6],
    out: &mut [f64],
) {
    let mut y = [0.0; 6];
    y[..rows.len].copy_from_slice(&rhs[rows.start..rows.start + rows.len]);
    ch.solve(&mut y);
    for (j, (o, c)) in out.iter_mut().zip(cols).enumerate() {
        *o = if active & (1 << j) == 0 {
            0.0
        } else {
            (0..rows.len).map(|r| c[rows.start + r] * y[r]).sum()
        };
    }
}

/// `J_S v` over the chosen rows (written to `out[rows.start..]`, the other rows zero).
pub(crate) fn jac_apply(cols: &[Col], active: u64, rows: Rows, v: &[f64]) -> [f64; 6] {
    let mut out = [0.0; 6];
    for (j, c) in cols.iter().enumerate() {
        if active & (1 << j) == 0 {
            continue;
        }
        for r in rows.start..rows.start + rows.len {
            out[r] += c[r] * v[j];
        }
    }
    out
}

#[inline]
pub(crate) fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_and_determinant() {
        // A = M M^T + I for a fixed M, solved against nalgebra's LU.
        let m = nalgebra::Matrix4::new(
            1.0, 2.0, 0.5, -1.0, 0.0, 1.0, 3.0, 2.0, 1.5, -0.5, 1.0, 0.0, 2.0, 1.0, 0.0, 1.0,
        );
        let a_na = m * m.transpose() + nalgebra::Matrix4::identity();
        let mut a = [[0.0; 6]; 6];
        for i in 0..4 {
            for j in 0..4 {
                a[i][j] = a_na[(i, j)];
            }
        }
        let ch = Cholesky::factor(&a, 4).unwrap();
        assert!((ch.sqrt_det().powi(2) - a_na.determinant()).abs() < 1e-9);
        let mut b = [1.0, -2.0, 0.5, 3.0, 0.0, 0.0];
        let x_na = a_na
            .lu()
            .solve(&nalgebra::Vector4::new(1.0, -2.0, 0.5, 3.0))
            .unwrap();
        ch.solve(&mut b);
        for i in 0..4 {
            assert!((b[i] - x_na[i]).abs() < 1e-12);
        }
        // Not positive definite.
        let mut bad = a;
        bad[0][0] = -1.0;
        assert!(Cholesky::factor(&bad, 4).is_none());
    }
}
