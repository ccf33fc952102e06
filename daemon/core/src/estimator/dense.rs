//! A straightforward dense implementation of the same filters, with a full 3n×3n covariance and
//! a dense 3×3n H. It is the reference the block-structured [`super::Kalman`] is tested against
//! and the baseline `jservo bench step` measures it against; the daemon never runs it.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::kalman::{KalmanConfig, Variant, MAX_WINDOW};

/// Dense Kalman-filter Jacobian estimator with `M = 3 N` states.
#[derive(Debug, Clone)]
pub struct DenseKalman<const N: usize, const M: usize> {
    variant: Variant,
    config: KalmanConfig,
    q_fixed: f64,
    x: SVector<f64, M>,
    p: SMatrix<f64, M, M>,
    q: SMatrix<f64, M, M>,
    v_cov: Matrix3<f64>,
    started: bool,
    window: [Vector3<f64>; MAX_WINDOW],
    window_len: usize,
    window_head: usize,
    /// Latest fading factor.
    pub lambda: f64,
}

impl<const N: usize, const M: usize> DenseKalman<N, M> {
    /// Same arguments as [`super::Kalman::new`]. Panics unless `M == 3 * N`.
    pub fn new(variant: Variant, config: KalmanConfig, j0: SMatrix<f64, 3, N>, ts: f64) -> Self {
        assert_eq!(M, 3 * N, "DenseKalman needs M = 3N states");
        let x = SVector::<f64, M>::from_fn(|k, _| j0[(k / N, k % N)]);
        DenseKalman {
            variant,
            config: KalmanConfig {
                window: config.window.clamp(1, MAX_WINDOW),
                ..config
            },
            q_fixed: config.q_rate * ts,
            x,
            p: SMatrix::<f64, M, M>::identity() * config.p0,
            q: match variant {
                Variant::Kf => SMatrix::<f64, M, M>::identity() * (config.q_rate * ts),
                _ => SMatrix::<f64, M, M>::zeros(),
            },
            v_cov: Matrix3::zeros(),
            started: false,
            window: [Vector3::zeros(); MAX_WINDOW],
            window_len: 0,
            window_head: 0,
            lambda: 1.0,
        }
    }

    /// The current estimate as a 3×n matrix.
    pub fn jacobian(&self) -> SMatrix<f64, 3, N> {
        SMatrix::<f64, 3, N>::from_fn(|r, c| self.x[r * N + c])
    }

    /// The full covariance.
    pub fn covariance(&self) -> &SMatrix<f64, M, M> {
        &self.p
    }

    /// One step, textbook form. Returns false when the step was skipped.
    pub fn update(&mut self, omega: &SVector<f64, N>, tip_velocity: &Vector3<f64>) -> bool {
        if omega.norm() < self.config.min_excitation {
            return false;
        }
        let mut h = SMatrix::<f64, 3, M>::zeros();
        for r in 0..3 {
            for c in 0..N {
                h[(r, r * N + c)] = omega[c];
            }
        }
        let r_mat = Matrix3::<f64>::identity() * self.config.r;
        let v = tip_velocity - h * self.x;
        let adaptive = self.variant != Variant::Kf;
        let mut lambda = 1.0;
        if adaptive {
            self.window[self.window_head] = v;
            self.window_head = (self.window_head + 1) % self.config.window;
            self.window_len = (self.window_len + 1).min(self.config.window);
            let vv = v * v.transpose();
            self.v_cov = if self.started {
                (self.v_cov * self.config.rho + vv) / (1.0 + self.config.rho)
            } else {
                vv
            };
            self.started = true;
            let n = self.v_cov - h * self.q * h.transpose() - r_mat * self.config.beta;
            let m = h * self.p * h.transpose();
            if m.trace() > f64::MIN_POSITIVE {
                lambda = (n.trace() / m.trace()).max(1.0);
            }
        }
        self.lambda = lambda;
        let delta = self.p * (lambda - 1.0) + self.q;
        let mut d = SVector::<f64, M>::repeat(1.0);
        if self.variant == Variant::Stkf {
            let p_max = self.config.p0 * self.config.bound_factor;
            for k in 0..M {
                let (pkk, dkk) = (self.p[(k, k)], delta[(k, k)]);
                if dkk > 0.0 && pkk + dkk > p_max {
                    d[k] = ((p_max - pkk).max(0.0) / dkk).sqrt();
                }
            }
        }
        let dm = SMatrix::<f64, M, M>::from_diagonal(&d);
        let p_pred = self.p + dm * delta * dm;
        let s = h * p_pred * h.transpose() + r_mat;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        let k = p_pred * h.transpose() * s_inv;
        self.x += k * v;
        self.p = (SMatrix::<f64, M, M>::identity() - k * h) * p_pred;
        if adaptive {
            let mut c = Matrix3::zeros();
            for w in &self.window[..self.window_len] {
                c += w * w.transpose();
            }
            c /= self.window_len as f64;
            self.q = k * c * k.transpose();
        } else {
            self.q = SMatrix::<f64, M, M>::identity() * self.q_fixed;
        }
        true
    }
}
