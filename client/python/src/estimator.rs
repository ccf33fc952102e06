//! `jservo.Estimator`: one of the core's estimators (`jservo_core::estimator::Estimator<N, M>`)
//! at a joint count and a task size chosen at run time, fed from numpy arrays.
//!
//! The joint count and the rows are compile-time sizes in the core; each (N, M) pair is
//! instantiated once here and dispatched on at construction ([`at_joints`]), so an update runs
//! the very code the daemon runs, with no copy into larger storage.

use std::sync::Arc;

use clap::Parser;
use jservo_core::estimator::{
    AnchoredConfig, Diagnostics, Estimator, EstimatorKind, EstimatorSetup, FilterChange, Outcome,
    Sample,
};
use jservo_core::health::{rank_lost, step_evidence, Health, HealthMonitor};
use jservo_core::task::{self, Task};
use jservo_flags::ControlArgs;
use jservo_model::joints::{at_joints, AtJoints};
use jservo_model::Kinematics;
use nalgebra::{SMatrix, SVector};
use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::robot::Robot;
use crate::shape::{matrix, rows_view, vector};

/// The daemon's estimator flags a Python `Estimator` takes as keywords (the same names with
/// `_` for `-`, the same parsers and ranges).
pub const SETTINGS: [&str; 6] = [
    "filter-r",
    "filter-p0",
    "filter-bound",
    "sensor-noise-m",
    "outlier-gate",
    "pose-weight",
];

/// The daemon's control flags, parsed on their own.
#[derive(Parser)]
#[command(name = "Estimator", no_binary_name = true)]
struct Flags {
    #[command(flatten)]
    control: ControlArgs,
}

/// What the Python class needs of any (N, M) estimator.
trait Dyn: Send + Sync {
    fn joints(&self) -> usize;
    fn rows(&self) -> usize;
    fn kind(&self) -> EstimatorKind;
    /// One aligned sample (`x`: M, `q`: N, checked by the caller).
    fn aligned(&mut self, x: &[f64], q: &[f64], t: f64) -> Outcome;
    /// One displacement from the last sample (or from the start).
    fn displaced(&mut self, dx: &[f64], dq: &[f64], dt: f64) -> Outcome;
    /// [`Dyn::displaced`] for each row of `dx` (K × M), `dq` (K × N), `dt` (K): how many
    /// were updates.
    fn displaced_many(&mut self, dx: &[f64], dq: &[f64], dt: &[f64]) -> usize;
    /// Ĵ, row-major.
    fn jacobian(&self) -> Vec<f64>;
    /// The covariance of Ĵ's entries (row-major order), where the estimator keeps one.
    fn covariance(&self) -> Option<Vec<f64>>;
    fn position(&self) -> Option<Vec<f64>>;
    fn diagnostics(&self) -> Diagnostics;
    fn health(&self) -> (&'static str, f64);
    fn reset(&mut self);
    /// A live filter setting (`stkf` and `kf`; false for the others).
    fn set_filter(&mut self, change: FilterChange) -> bool;
    /// Benchmark: the core's `Estimator::update` alone on the aligned samples `x`, `q`, `t`
    /// (flattened), prepared before the clock starts; the nanoseconds it took.
    fn time_core(&mut self, x: &[f64], q: &[f64], t: &[f64]) -> f64;
}

struct Typed<const N: usize, const M: usize> {
    est: Estimator<N, M>,
    health: HealthMonitor,
    /// The last sample's joints, task coordinates and time (the displacement form adds to it).
    last: Option<(SVector<f64, N>, SVector<f64, M>, f64)>,
    /// Where the displacement form starts: the joints `q0` (task coordinates 0, time 0).
    q0: SVector<f64, N>,
}

impl<const N: usize, const M: usize> Typed<N, M> {
    fn step(&mut self, x: SVector<f64, M>, q: SVector<f64, N>, t: f64) -> Outcome {
        let sample = Sample { tip: x, q, time: t };
        let outcome = self.est.update(&sample);
        // A non-finite sample is skipped and is no start for the next displacement.
        if outcome != Outcome::Skipped || sample.is_finite() {
            self.last = Some((q, x, t));
        }
        let (nis, pinned) = step_evidence(outcome, self.est.diagnostics());
        // No goal here to judge a lasting rank loss against: the monitor judges the
        // innovations, and `health` looks at Ĵ's rank when asked.
        self.health.update_innovations(t, nis, pinned);
        outcome
    }
}

impl<const N: usize, const M: usize> Dyn for Typed<N, M> {
    fn joints(&self) -> usize {
        N
    }
    fn rows(&self) -> usize {
        M
    }
    fn kind(&self) -> EstimatorKind {
        self.est.kind()
    }
    fn aligned(&mut self, x: &[f64], q: &[f64], t: f64) -> Outcome {
        self.step(
            SVector::from_column_slice(x),
            SVector::from_column_slice(q),
            t,
        )
    }
    fn displaced(&mut self, dx: &[f64], dq: &[f64], dt: f64) -> Outcome {
        let (q, x, t) = match self.last {
            Some(last) => last,
            None => {
                // The start is the first sample: the filters anchor there.
                self.step(SVector::zeros(), self.q0, 0.0);
                (self.q0, SVector::zeros(), 0.0)
            }
        };
        self.step(
            x + SVector::<f64, M>::from_column_slice(dx),
            q + SVector::<f64, N>::from_column_slice(dq),
            t + dt,
        )
    }
    fn displaced_many(&mut self, dx: &[f64], dq: &[f64], dt: &[f64]) -> usize {
        let mut updated = 0;
        for ((dx, dq), dt) in dx.chunks_exact(M).zip(dq.chunks_exact(N)).zip(dt) {
            updated += usize::from(self.displaced(dx, dq, *dt) == Outcome::Updated);
        }
        updated
    }
    fn jacobian(&self) -> Vec<f64> {
        row_major(self.est.jacobian())
    }
    fn covariance(&self) -> Option<Vec<f64>> {
        let size = M * N;
        let mut out = vec![0.0; size * size];
        let mut put = |i: usize, j: usize, block: &SMatrix<f64, N, N>| {
            for a in 0..N {
                for b in 0..N {
                    out[(i * N + a) * size + j * N + b] = block[(a, b)];
                }
            }
        };
        match &self.est {
            // Rows of Ĵ are uncorrelated and share one covariance.
            Estimator::Anchored(f) => {
                let g = f.jacobian_row_covariance();
                for i in 0..M {
                    put(i, i, &g);
                }
            }
            Estimator::Kalman(_, k) => {
                for i in 0..M {
                    for j in 0..M {
                        put(i, j, &k.covariance_block(i, j));
                    }
                }
            }
            Estimator::Broyden(..) | Estimator::Model(_) => return None,
        }
        Some(out)
    }
    fn position(&self) -> Option<Vec<f64>> {
        self.est.position().map(|p| p.as_slice().to_vec())
    }
    fn diagnostics(&self) -> Diagnostics {
        *self.est.diagnostics()
    }
    fn health(&self) -> (&'static str, f64) {
        let mut h = self.health.health();
        if h == Health::Ok && rank_lost(&task::position_rows(self.est.jacobian())) {
            h = Health::Singular;
        }
        (h.as_str(), self.health.nis_mean())
    }
    fn reset(&mut self) {
        self.est.reset();
        self.health.reset();
        self.last = None;
    }
    fn set_filter(&mut self, change: FilterChange) -> bool {
        match &mut self.est {
            Estimator::Anchored(a) => {
                let cfg = change.apply(a.config());
                a.set_config(cfg);
                true
            }
            _ => false,
        }
    }
    fn time_core(&mut self, x: &[f64], q: &[f64], t: &[f64]) -> f64 {
        let samples: Vec<Sample<N, M>> = (0..t.len())
            .map(|k| Sample {
                tip: SVector::from_column_slice(&x[k * M..(k + 1) * M]),
                q: SVector::from_column_slice(&q[k * N..(k + 1) * N]),
                time: t[k],
            })
            .collect();
        let start = std::time::Instant::now();
        for s in &samples {
            std::hint::black_box(self.est.update(std::hint::black_box(s)));
        }
        start.elapsed().as_secs_f64() * 1e9
    }
}

/// `m`'s entries row by row.
pub fn row_major<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

/// The build job: everything but the sizes.
struct Build<'a> {
    kind: EstimatorKind,
    rows: usize,
    setup: &'a SetupParts,
    j0: Option<Vec<f64>>,
    q0: Option<Vec<f64>>,
    robot: Option<&'a Robot>,
}

/// The settings, before the joint count is known.
struct SetupParts {
    anchored: AnchoredConfig,
    kalman: jservo_core::estimator::KalmanConfig,
    task: Task,
    ts: f64,
}

impl AtJoints for Build<'_> {
    type Output = Result<Box<dyn Dyn>, String>;
    fn at<const N: usize>(self) -> Self::Output {
        match self.rows {
            3 => self.sized::<N, 3>(),
            6 => self.sized::<N, 6>(),
            r => Err(format!("rows must be 3 (position) or 6 (pose), got {r}")),
        }
    }
}

impl Build<'_> {
    fn sized<const N: usize, const M: usize>(self) -> Result<Box<dyn Dyn>, String> {
        let q0 = match &self.q0 {
            Some(q) => SVector::<f64, N>::from_column_slice(q),
            None => SVector::zeros(),
        };
        let nominal: Option<Arc<dyn Kinematics<N>>> = match self.robot {
            Some(r) => Some(r.kinematics::<N>()?),
            None => None,
        };
        let j0 = match (&self.j0, &nominal) {
            (Some(j), _) => SMatrix::<f64, M, N>::from_row_slice(j),
            (None, Some(kin)) => self
                .setup
                .task
                .jacobian::<M, N>(kin.as_ref(), &q0, &SVector::zeros())
                .ok_or_else(|| {
                    format!(
                        "{} has no orientations, so no pose Jacobian: use rows=3",
                        kin.name()
                    )
                })?,
            (None, None) => SMatrix::zeros(),
        };
        if self.kind == EstimatorKind::Model && nominal.is_none() {
            return Err("the `model` estimator is the robot's own Jacobian: give robot=".into());
        }
        let nominal = nominal.unwrap_or_else(|| Arc::new(Unknown::<N>::default()));
        let setup = EstimatorSetup {
            anchored: self.setup.anchored,
            kalman: self.setup.kalman,
            broyden_gain: 1.0,
            nominal,
            ts: self.setup.ts,
            task: self.setup.task,
        };
        Ok(Box::new(Typed {
            est: Estimator::<N, M>::new(self.kind, &setup, j0),
            health: HealthMonitor::for_rows(M),
            last: None,
            q0,
        }))
    }
}

/// The stand-in model of an estimator built without a robot: only `model` would use it, and
/// that is refused without one.
struct Unknown<const N: usize> {
    names: [&'static str; N],
    limits: [jservo_model::JointLimit; N],
}

impl<const N: usize> Default for Unknown<N> {
    fn default() -> Self {
        Unknown {
            names: [""; N],
            limits: [jservo_model::JointLimit {
                lower: f64::NEG_INFINITY,
                upper: f64::INFINITY,
            }; N],
        }
    }
}

impl<const N: usize> Kinematics<N> for Unknown<N> {
    fn name(&self) -> &'static str {
        "none"
    }
    fn joint_names(&self) -> &[&'static str; N] {
        &self.names
    }
    fn limits(&self) -> &[jservo_model::JointLimit; N] {
        &self.limits
    }
    fn forward(&self, _q: &SVector<f64, N>) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::zeros()
    }
    fn jacobian(&self, _q: &SVector<f64, N>) -> SMatrix<f64, 3, N> {
        SMatrix::zeros()
    }
}

/// An online Jacobian estimator of the daemon's (`stkf`, `kf`, `stkf-paper`, `broyden`,
/// `model`).
#[pyclass(module = "jservo._jservo", name = "Estimator")]
pub struct PyEstimator {
    inner: Box<dyn Dyn>,
}

fn outcome_name(o: Outcome) -> &'static str {
    match o {
        Outcome::Updated => "updated",
        Outcome::Rejected => "rejected",
        Outcome::Skipped => "skipped",
        Outcome::Reset => "reset",
    }
}

#[pymethods]
impl PyEstimator {
    /// `flags` are the daemon's estimator flags as `--name=value` words (the Python wrapper
    /// makes them from keywords).
    #[new]
    #[pyo3(signature = (kind, joints, rows, flags, ts, j0=None, q0=None, robot=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        kind: &str,
        joints: usize,
        rows: usize,
        flags: Vec<String>,
        ts: f64,
        j0: Option<PyReadonlyArray2<'_, f64>>,
        q0: Option<PyReadonlyArray1<'_, f64>>,
        robot: Option<PyRef<'_, Robot>>,
    ) -> PyResult<Self> {
        let kind = kind
            .parse::<EstimatorKind>()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let parsed = Flags::try_parse_from(&flags).map_err(crate::clap_error)?;
        if !(ts.is_finite() && ts > 0.0) {
            return Err(PyValueError::new_err(format!(
                "ts must be a positive number of seconds, got {ts}"
            )));
        }
        if let Some(r) = &robot {
            if r.dof() != joints {
                return Err(PyValueError::new_err(format!(
                    "joints={joints}, but the robot {} has {} joints",
                    r.name(),
                    r.dof()
                )));
            }
        }
        let setup = SetupParts {
            anchored: parsed.control.anchored(),
            kalman: parsed
                .control
                .kalman()
                .map_err(|e| PyValueError::new_err(e.to_string()))?,
            task: parsed.control.pose().map_err(PyValueError::new_err)?,
            ts,
        };
        let j0 = j0.map(|a| matrix(&a, "j0", rows, joints)).transpose()?;
        let q0 = q0.map(|a| vector(&a, "q0", joints)).transpose()?;
        let job = Build {
            kind,
            rows,
            setup: &setup,
            j0,
            q0,
            robot: robot.as_deref(),
        };
        let inner = at_joints(joints, job)
            .ok_or_else(|| {
                PyValueError::new_err(format!(
                    "joints must be within 1..={}, got {joints}",
                    jservo_model::joints::MAX_DOF
                ))
            })?
            .map_err(PyValueError::new_err)?;
        Ok(PyEstimator { inner })
    }

    /// One step of the displacement form: the joints moved by `dq` and the task coordinates by
    /// `dx` over `dt` seconds since the last sample. Returns what the update did.
    fn update(
        &mut self,
        dq: PyReadonlyArray1<'_, f64>,
        dx: PyReadonlyArray1<'_, f64>,
        dt: f64,
    ) -> PyResult<&'static str> {
        let dq = crate::shape::slice(&dq, "dq", self.inner.joints())?;
        let dx = crate::shape::slice(&dx, "dx", self.inner.rows())?;
        Ok(outcome_name(self.inner.displaced(dx, dq, dt)))
    }

    /// One time-aligned sample, as the daemon feeds it: the task coordinates `x` measured at
    /// time `t` (seconds) and the joints `q` at that instant.
    fn update_aligned(
        &mut self,
        x: PyReadonlyArray1<'_, f64>,
        q: PyReadonlyArray1<'_, f64>,
        t: f64,
    ) -> PyResult<&'static str> {
        let x = crate::shape::slice(&x, "x", self.inner.rows())?;
        let q = crate::shape::slice(&q, "q", self.inner.joints())?;
        Ok(outcome_name(self.inner.aligned(x, q, t)))
    }

    /// Many displacement steps at once: `dq` (K, joints), `dx` (K, rows), `dt` (K,). Returns
    /// the number of updates applied.
    fn update_many(
        &mut self,
        dq: PyReadonlyArray2<'_, f64>,
        dx: PyReadonlyArray2<'_, f64>,
        dt: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<usize> {
        let k = dt.len();
        let (n, m) = (self.inner.joints(), self.inner.rows());
        let dq = rows_view(&dq, "dq", k, n)?;
        let dx = rows_view(&dx, "dx", k, m)?;
        let dt = dt.as_slice()?;
        Ok(self.inner.displaced_many(dx, dq, dt))
    }

    /// Benchmark (docs/make-python.py): the core's `Estimator::update` alone, in Rust, on
    /// the aligned samples `x` (K, rows), `q` (K, joints), `t` (K,): nanoseconds per update.
    fn time_core_update(
        &mut self,
        x: PyReadonlyArray2<'_, f64>,
        q: PyReadonlyArray2<'_, f64>,
        t: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<f64> {
        let k = t.len();
        let x = matrix(&x, "x", k, self.inner.rows())?;
        let q = matrix(&q, "q", k, self.inner.joints())?;
        let t = t.as_slice()?;
        Ok(self.inner.time_core(&x, &q, t) / k.max(1) as f64)
    }

    /// The estimate Ĵ, (rows, joints).
    #[getter]
    fn jacobian<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        crate::shape::array2(
            py,
            self.inner.jacobian(),
            self.inner.rows(),
            self.inner.joints(),
        )
    }

    /// The covariance of Ĵ's entries in row-major order, (rows·joints, rows·joints); None for
    /// `broyden` and `model`, which keep none.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray2<f64>>>> {
        let size = self.inner.rows() * self.inner.joints();
        self.inner
            .covariance()
            .map(|c| crate::shape::array2(py, c, size, size))
            .transpose()
    }

    /// The filtered task coordinates at the last sample (`stkf`, `kf`), else None.
    #[getter]
    fn position<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.inner.position().map(|p| PyArray1::from_vec(py, p))
    }

    /// The daemon's health verdict on this estimate: `innovations-high` (its NIS mean above
    /// 10 × rows, or its noise estimate pinned, for 3 s of sample time), else `singular` (Ĵ
    /// has lost rank now: σ_min < 1e-3 σ_max of its position rows), else `ok`.
    #[getter]
    fn health(&self) -> &'static str {
        self.inner.health().0
    }

    /// The estimator's counters and latest figures, as a dict.
    #[getter]
    fn diagnostics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = self.inner.diagnostics();
        let out = PyDict::new(py);
        out.set_item("innovation", d.innovation.as_slice().to_vec())?;
        out.set_item("nis", d.nis)?;
        out.set_item("nis_mean", self.inner.health().1)?;
        out.set_item("sigma", d.sigma)?;
        out.set_item("rejections", d.rejections)?;
        out.set_item("lambda", d.lambda)?;
        out.set_item("trace_p", d.trace_p)?;
        out.set_item("updates", d.updates)?;
        out.set_item("skips", d.skips)?;
        out.set_item("resets", d.resets)?;
        Ok(out)
    }

    /// The estimator's name.
    #[getter]
    fn kind(&self) -> &'static str {
        self.inner.kind().as_str()
    }

    /// The joint count.
    #[getter]
    fn joints(&self) -> usize {
        self.inner.joints()
    }

    /// The task's rows.
    #[getter]
    fn rows(&self) -> usize {
        self.inner.rows()
    }

    /// One live filter setting, `key=value`, as `jservo estimator --set` gives it to the
    /// daemon's `stkf` or `kf`: from the next sample on.
    fn set_filter(&mut self, setting: &str) -> PyResult<String> {
        let change = FilterChange::parse(setting).map_err(PyValueError::new_err)?;
        if !self.inner.set_filter(change) {
            return Err(PyValueError::new_err(format!(
                "{change}: the live filter settings are stkf's and kf's, not {}'s",
                self.inner.kind()
            )));
        }
        Ok(change.to_string())
    }

    /// Back to the initial Jacobian (counted as a reset); the next sample starts afresh.
    fn reset(&mut self) {
        self.inner.reset();
    }

    fn __repr__(&self) -> String {
        format!(
            "Estimator({:?}, joints={}, rows={})",
            self.inner.kind().as_str(),
            self.inner.joints(),
            self.inner.rows()
        )
    }
}
