//! A straightforward dense implementation of the same filters, with a full covariance and a
//! dense H. It is the reference the block-structured [`super::Kalman`] and
//! [`super::Anchored`] are tested against and the baseline `jservo bench step` measures them
//! against; the daemon never runs it.

use nalgebra::{SMatrix, SVector};

use super::kalman::{KalmanConfig, Variant, MAX_WINDOW};

/// The velocity-form Kalman-filter Jacobian estimator written densely for a task of `R` rows
/// (3: the tip's position; 6: its pose), with `S = R·N` states `vec_row(J)`.
#[derive(Debug, Clone)]
pub struct DenseKalman<const R: usize, const N: usize, const S: usize> {
    variant: Variant,
    config: KalmanConfig,
    q_fixed: f64,
    x: SVector<f64, S>,
    p: SMatrix<f64, S, S>,
    q: SMatrix<f64, S, S>,
    v_cov: SMatrix<f64, R, R>,
    started: bool,
    window: [SVector<f64, R>; MAX_WINDOW],
    window_len: usize,
    window_head: usize,
    /// Latest fading factor.
    pub lambda: f64,
}

impl<const R: usize, const N: usize, const S: usize> DenseKalman<R, N, S> {
    /// Same arguments as [`super::Kalman::new`]. Panics unless `S == R · N`.
    pub fn new(variant: Variant, config: KalmanConfig, j0: SMatrix<f64, R, N>, ts: f64) -> Self {
        assert_eq!(S, R * N, "DenseKalman needs S = R·N states");
        let x = SVector::<f64, S>::from_fn(|k, _| j0[(k / N, k % N)]);
        DenseKalman {
            variant,
            config: KalmanConfig {
                window: config.window.clamp(1, MAX_WINDOW),
                ..config
            },
            q_fixed: config.q_rate * ts,
            x,
            p: SMatrix::<f64, S, S>::identity() * config.p0,
            q: match variant {
                Variant::Kf => SMatrix::<f64, S, S>::identity() * (config.q_rate * ts),
                _ => SMatrix::<f64, S, S>::zeros(),
            },
            v_cov: SMatrix::zeros(),
            started: false,
            window: [SVector::zeros(); MAX_WINDOW],
            window_len: 0,
            window_head: 0,
            lambda: 1.0,
        }
    }

    /// The current estimate as an R×n matrix.
    pub fn jacobian(&self) -> SMatrix<f64, R, N> {
        SMatrix::<f64, R, N>::from_fn(|r, c| self.x[r * N + c])
    }

    /// The full covariance.
    pub fn covariance(&self) -> &SMatrix<f64, S, S> {
        &self.p
    }

    /// One step, textbook form. Returns false when the step was skipped.
    pub fn update(&mut self, omega: &SVector<f64, N>, tip_velocity: &SVector<f64, R>) -> bool {
        if omega.norm() < self.config.min_excitation {
            return false;
        }
        let mut h = SMatrix::<f64, R, S>::zeros();
        for r in 0..R {
            for c in 0..N {
                h[(r, r * N + c)] = omega[c];
            }
        }
        let r_mat = SMatrix::<f64, R, R>::identity() * self.config.r;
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
        let mut d = SVector::<f64, S>::repeat(1.0);
        if self.variant == Variant::Stkf {
            let p_max = self.config.p0 * self.config.bound_factor;
            for k in 0..S {
                let (pkk, dkk) = (self.p[(k, k)], delta[(k, k)]);
                if dkk > 0.0 && pkk + dkk > p_max {
                    d[k] = ((p_max - pkk).max(0.0) / dkk).sqrt();
                }
            }
        }
        let dm = SMatrix::<f64, S, S>::from_diagonal(&d);
        let p_pred = self.p + dm * delta * dm;
        let s = h * p_pred * h.transpose() + r_mat;
        let Some(s_inv) = s.cholesky().map(|c| c.inverse()) else {
            return false;
        };
        let k = p_pred * h.transpose() * s_inv;
        self.x += k * v;
        self.p = (SMatrix::<f64, S, S>::identity() - k * h) * p_pred;
        if adaptive {
            let mut c = SMatrix::<f64, R, R>::zeros();
            for w in &self.window[..self.window_len] {
                c += w * w.transpose();
            }
            c /= self.window_len as f64;
            self.q = k * c * k.transpose();
        } else {
            self.q = SMatrix::<f64, S, S>::identity() * self.q_fixed;
        }
        true
    }
}

/// The anchored filter of [`super::anchored`] written densely for an M-dimensional task (3:
/// the tip's position; 6: its pose): the state `[p; vec_row(J)]` with `S = M + M·N` entries, a
/// full S×S covariance, the textbook `F`, `H`, `Q`. The reference the block-structured
/// [`super::Anchored`] is tested against, and `jservo bench step`'s baseline; the daemon never
/// runs it.
#[derive(Debug, Clone)]
pub struct DenseAnchored<const M: usize, const N: usize, const S: usize> {
    variant: super::AnchoredVariant,
    cfg: super::AnchoredConfig,
    x: SVector<f64, S>,
    p: SMatrix<f64, S, S>,
    v_cov: SMatrix<f64, M, M>,
    started_v: bool,
    last_q: Option<SVector<f64, N>>,
    in_a_row: u32,
    updates: u64,
    /// Normalised innovation squared of the last sample.
    pub nis: f64,
    /// Latest fading factor.
    pub lambda: f64,
}

impl<const M: usize, const N: usize, const S: usize> DenseAnchored<M, N, S> {
    /// Same arguments as [`super::Anchored::new`]. Panics unless `S == M + M N`.
    pub fn new(
        variant: super::AnchoredVariant,
        cfg: super::AnchoredConfig,
        j0: SMatrix<f64, M, N>,
    ) -> Self {
        assert_eq!(S, M + M * N, "DenseAnchored needs S = M + MN states");
        let mut x = SVector::<f64, S>::zeros();
        let mut p = SMatrix::<f64, S, S>::zeros();
        for k in 0..M * N {
            x[M + k] = j0[(k / N, k % N)];
            p[(M + k, M + k)] = cfg.p0;
        }
        DenseAnchored {
            variant,
            cfg,
            x,
            p,
            v_cov: SMatrix::zeros(),
            started_v: false,
            last_q: None,
            in_a_row: 0,
            updates: 0,
            nis: 0.0,
            lambda: 1.0,
        }
    }

    /// The Jacobian estimate.
    pub fn jacobian(&self) -> SMatrix<f64, M, N> {
        SMatrix::<f64, M, N>::from_fn(|i, k| self.x[M + i * N + k])
    }

    /// The position estimate.
    pub fn position(&self) -> SVector<f64, M> {
        self.x.fixed_rows::<M>(0).into_owned()
    }

    /// The covariance.
    pub fn covariance(&self) -> &SMatrix<f64, S, S> {
        &self.p
    }

    /// One sample; returns `Some(true)` if it updated, `Some(false)` if the gate refused it,
    /// `None` if it only anchored the position.
    pub fn update(&mut self, z: &SVector<f64, M>, q: &SVector<f64, N>) -> Option<bool> {
        let r = self.cfg.sigma.max(1e-9).powi(2);
        let Some(last) = self.last_q else {
            self.x.fixed_rows_mut::<M>(0).copy_from(z);
            for a in 0..M {
                for b in 0..S {
                    self.p[(a, b)] = 0.0;
                    self.p[(b, a)] = 0.0;
                }
                self.p[(a, a)] = r;
            }
            self.last_q = Some(*q);
            return None;
        };
        let dq = q - last;
        self.last_q = Some(*q);
        let motion = dq.norm();
        let mut f = SMatrix::<f64, S, S>::identity();
        for a in 0..M {
            for k in 0..N {
                f[(a, M + a * N + k)] = dq[k];
            }
        }
        let x_pred = f * self.x;
        let p0 = f * self.p * f.transpose();
        let q_j = self.cfg.q_motion * motion + (self.cfg.j_curvature * motion).powi(2);
        let q_p = (0.5 * self.cfg.curvature * motion * motion).powi(2);
        let nu = z - x_pred.fixed_rows::<M>(0);
        // The gate, on the prediction before any fading (the position is never faded, so S
        // is the same either way); a refused innovation does not enter V.
        let s = p0.fixed_view::<M, M>(0, 0) + SMatrix::<f64, M, M>::identity() * (r + q_p);
        let s_inv = s.try_inverse().expect("S is positive definite");
        self.nis = (nu.transpose() * s_inv * nu)[0];
        let p_max = self.cfg.p0 * self.cfg.bound_factor;
        let mut pm = p0;
        for k in 0..S {
            pm[(k, k)] += if k < M {
                q_p
            } else {
                q_j.min((p_max - p0[(k, k)]).max(0.0))
            };
        }
        let gate = super::anchored::gate_in_force(&self.cfg, self.updates);
        if gate > 0.0 && self.nis > gate && self.in_a_row < self.cfg.max_rejections {
            self.in_a_row += 1;
            self.lambda = 1.0;
            self.x = x_pred;
            self.p = pm;
            return Some(false);
        }
        if gate > 0.0 && self.in_a_row >= self.cfg.max_rejections && self.nis > gate {
            self.in_a_row = 0;
            self.x = x_pred;
            self.x.fixed_rows_mut::<M>(0).copy_from(z);
            self.p = pm;
            for a in 0..M {
                for b in 0..S {
                    self.p[(a, b)] = 0.0;
                    self.p[(b, a)] = 0.0;
                }
                self.p[(a, a)] = r;
            }
            return None;
        }
        self.in_a_row = 0;
        let nnt = nu * nu.transpose();
        self.v_cov = if self.started_v {
            (self.v_cov * self.cfg.rho + nnt) / (1.0 + self.cfg.rho)
        } else {
            self.started_v = true;
            nnt
        };
        let mut lambda = 1.0;
        if self.variant == super::AnchoredVariant::Stkf && self.updates >= self.cfg.gate_after {
            let tr_n = self.v_cov.trace() - M as f64 * (q_p + self.cfg.beta * r);
            let tr_m = p0.fixed_view::<M, M>(0, 0).trace();
            if tr_m > 0.0 && tr_n > tr_m {
                lambda = tr_n / tr_m;
            }
        }
        if lambda > 1.0 {
            let d = SVector::<f64, S>::from_fn(|k, _| {
                let delta = (lambda - 1.0) * p0[(k, k)];
                if k < M {
                    0.0
                } else if delta <= 0.0 {
                    1.0
                } else {
                    ((p_max - pm[(k, k)]).max(0.0) / delta).sqrt().min(1.0)
                }
            });
            for a in 0..S {
                for b in 0..S {
                    pm[(a, b)] += (lambda - 1.0) * p0[(a, b)] * d[a] * d[b];
                }
            }
        }
        self.lambda = lambda;
        let s = pm.fixed_view::<M, M>(0, 0) + SMatrix::<f64, M, M>::identity() * r;
        let s_inv = s.try_inverse().expect("S is positive definite");
        let pht = pm.fixed_view::<S, M>(0, 0).into_owned();
        let k = pht * s_inv;
        self.x = x_pred + k * nu;
        let p = pm - k * s * k.transpose();
        self.p = (p + p.transpose()) * 0.5;
        self.updates += 1;
        Some(true)
    }
}
