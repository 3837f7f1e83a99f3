//! Instrument decoupling (8): wrist angles (roll, pitch, yaw) to the four servo angles of the
//! cable-driven instrument, and its least-squares inverse.

use crate::error::{Error, Result, check_finite};

/// The coupling matrix of (8):
/// ```text
/// [ 0    k_p1 k_y1 off1 ]   [roll ]   [M1]
/// [ 0    k_p2 k_y2 off2 ] * [pitch] = [M2]
/// [ k_r  0    0    off3 ]   [yaw  ]   [M3]
/// [ 0    k_p3 0    off4 ]   [ 1   ]   [M4]
/// ```
/// Roll is motor 3 alone; yaw combines motors 1 and 2; pitch motors 1, 2 and 4 (thesis 3.4).
/// The thesis gives no numbers; the defaults are an example with full column rank, to be
/// replaced by the calibration of the real instrument.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InstrumentCoupling {
    /// `k_r`.
    pub k_r: f64,
    /// `k_p1, k_p2, k_p3`.
    pub k_p: [f64; 3],
    /// `k_y1, k_y2`.
    pub k_y: [f64; 2],
    /// Motor offsets `theta_Mi_offset` (rad).
    pub offsets: [f64; 4],
}

impl Default for InstrumentCoupling {
    fn default() -> Self {
        Self {
            k_r: 1.0,
            k_p: [-0.5, -0.5, 1.0],
            k_y: [1.0, -1.0],
            offsets: [0.0; 4],
        }
    }
}

impl InstrumentCoupling {
    fn matrix(&self) -> [[f64; 3]; 4] {
        [
            [0.0, self.k_p[0], self.k_y[0]],
            [0.0, self.k_p[1], self.k_y[1]],
            [self.k_r, 0.0, 0.0],
            [0.0, self.k_p[2], 0.0],
        ]
    }

    /// (8): motor angles `[M1, M2, M3, M4]` for wrist angles `[roll, pitch, yaw]`.
    pub fn motors(&self, wrist: &[f64; 3]) -> [f64; 4] {
        let a = self.matrix();
        let mut m = [0.0; 4];
        for i in 0..4 {
            m[i] = a[i][0] * wrist[0] + a[i][1] * wrist[1] + a[i][2] * wrist[2] + self.offsets[i];
        }
        m
    }

    /// The inverse of (8) by least squares: the wrist angles whose motor angles are closest to
    /// `motors` (exact for angles produced by [`InstrumentCoupling::motors`]).
    ///
    /// # Errors
    /// [`Error::NotFinite`] for NaN input; [`Error::InvalidParameter`] when the coupling matrix
    /// is rank-deficient.
    pub fn wrist(&self, motors: &[f64; 4]) -> Result<[f64; 3]> {
        check_finite("motors", motors)?;
        let a = self.matrix();
        let b: [f64; 4] = std::array::from_fn(|i| motors[i] - self.offsets[i]);
        // Normal equations A^T A x = A^T b (3 x 3), solved by Cramer's rule.
        let mut ata = [[0.0; 3]; 3];
        let mut atb = [0.0; 3];
        for r in 0..4 {
            for i in 0..3 {
                atb[i] += a[r][i] * b[r];
                for j in 0..3 {
                    ata[i][j] += a[r][i] * a[r][j];
                }
            }
        }
        let det = det3(&ata);
        if det.abs() < 1e-12 {
            return Err(Error::InvalidParameter {
                what: "instrument coupling determinant",
                value: det,
                reason: "the coupling matrix must have full column rank",
            });
        }
        let mut x = [0.0; 3];
        for (k, xk) in x.iter_mut().enumerate() {
            let mut m = ata;
            for (row, &v) in m.iter_mut().zip(&atb) {
                row[k] = v;
            }
            *xk = det3(&m) / det;
        }
        Ok(x)
    }
}

fn det3(m: &[[f64; 3]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decoupling_round_trips_and_matches_the_matrix() {
        let c = InstrumentCoupling {
            offsets: [0.1, -0.2, 0.3, 0.05],
            ..Default::default()
        };
        for w in [[0.0, 0.0, 0.0], [0.3, -0.7, 1.2], [-2.0, 1.5, -1.5]] {
            let m = c.motors(&w);
            // Row by row from (8): roll only moves M3, yaw only M1/M2.
            assert!((m[2] - (c.k_r * w[0] + 0.3)).abs() < 1e-15);
            assert!((m[3] - (c.k_p[2] * w[1] + 0.05)).abs() < 1e-15);
            let back = c.wrist(&m).unwrap();
            for k in 0..3 {
                assert!((back[k] - w[k]).abs() < 1e-12, "{w:?} -> {back:?}");
            }
        }
        let singular = InstrumentCoupling {
            k_r: 0.0,
            ..Default::default()
        };
        assert!(singular.wrist(&[0.0; 4]).is_err());
        assert!(c.wrist(&[f64::NAN, 0.0, 0.0, 0.0]).is_err());
    }
}
