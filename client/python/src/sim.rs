//! `jservo.sim`: `jservo sim`'s run, through the client's own code
//! (`jservo_client::command::sim::simulate`), with every step kept as numpy arrays.

use clap::{CommandFactory, Parser};
use jservo_client::command::sim::{simulate, Watch};
use jservo_core::offline::StepRecord;
use jservo_flags::sim::SimArgs;
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// `jservo sim`'s flags on their own.
#[derive(Parser)]
#[command(name = "sim", no_binary_name = true)]
struct Flags {
    #[command(flatten)]
    sim: SimArgs,
}

/// Every step's figures, column by column.
#[derive(Default)]
struct Series {
    joints: usize,
    steps: usize,
    t: Vec<f64>,
    q: Vec<f64>,
    omega: Vec<f64>,
    tip: Vec<f64>,
    true_tip: Vec<f64>,
    target: Vec<f64>,
    error: Vec<f64>,
    j_hat: Vec<f64>,
    j_true: Vec<f64>,
    innovation: Vec<f64>,
    lambda: Vec<f64>,
    trace_p: Vec<f64>,
}

impl Watch for Series {
    fn step<const N: usize>(&mut self, r: &StepRecord<N>) -> std::io::Result<()> {
        self.joints = N;
        self.steps += 1;
        self.t.push(r.t);
        self.q.extend_from_slice(r.q.as_slice());
        self.omega.extend_from_slice(r.omega.as_slice());
        self.tip.extend_from_slice(r.measured.as_slice());
        self.true_tip.extend_from_slice(r.true_tip.as_slice());
        self.target.extend_from_slice(r.desired.as_slice());
        self.error.extend_from_slice(r.error.as_slice());
        for row in 0..3 {
            self.j_hat.extend(r.j_hat.row(row).iter());
            self.j_true.extend(r.j_true.row(row).iter());
        }
        self.innovation.extend_from_slice(r.innovation.as_slice());
        self.lambda.push(r.lambda);
        self.trace_p.push(r.trace_p);
        Ok(())
    }
}

impl Series {
    /// Room for `steps` steps of up to `joints` joints.
    fn reserve(&mut self, steps: usize, joints: usize) {
        for (v, per) in [
            (&mut self.t, 1),
            (&mut self.lambda, 1),
            (&mut self.trace_p, 1),
            (&mut self.q, joints),
            (&mut self.omega, joints),
            (&mut self.tip, 3),
            (&mut self.true_tip, 3),
            (&mut self.target, 3),
            (&mut self.error, 3),
            (&mut self.innovation, 3),
            (&mut self.j_hat, 3 * joints),
            (&mut self.j_true, 3 * joints),
        ] {
            v.reserve(steps * per);
        }
    }

    fn into_dict(self, py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
        let (k, n) = (self.steps, self.joints);
        let out = PyDict::new(py);
        let put = |name: &str, data: Vec<f64>, shape: &[usize]| -> PyResult<()> {
            out.set_item(name, PyArray1::from_vec(py, data).reshape(shape)?)
        };
        put("t", self.t, &[k])?;
        put("q", self.q, &[k, n])?;
        put("omega", self.omega, &[k, n])?;
        put("tip", self.tip, &[k, 3])?;
        put("true_tip", self.true_tip, &[k, 3])?;
        put("target", self.target, &[k, 3])?;
        put("error", self.error, &[k, 3])?;
        put("j_hat", self.j_hat, &[k, 3, n])?;
        put("j_true", self.j_true, &[k, 3, n])?;
        put("innovation", self.innovation, &[k, 3])?;
        put("lambda", self.lambda, &[k])?;
        put("trace_p", self.trace_p, &[k])?;
        Ok(out)
    }
}

/// Runs `jservo sim` with `flags` (`--name=value` words); the summary as `jservo sim --json`
/// prints it (text) and the arrays.
#[pyfunction]
pub fn sim(py: Python<'_>, flags: Vec<String>) -> PyResult<(String, Bound<'_, PyDict>)> {
    let parsed = Flags::try_parse_from(&flags).map_err(crate::clap_error)?;
    let mut series = Series::default();
    // Room for every step (the excitation's too), so the columns never move while they grow.
    if let Ok(spec) = parsed.sim.base_spec() {
        let steps = ((spec.duration_s + spec.excite_s) * spec.rate_hz).ceil() as usize + 2;
        series.reserve(steps, jservo_model::joints::MAX_DOF);
    }
    // The run holds no Python object: other Python threads go on meanwhile.
    let run = py
        .detach(|| simulate(&parsed.sim, &mut series))
        .map_err(crate::anyhow_error)?;
    Ok((run.json().to_string(), series.into_dict(py)?))
}

/// The flags `sim` takes, as keyword names (`-` for `_`): what the Python wrapper checks
/// keywords against.
#[pyfunction]
pub fn sim_keywords() -> Vec<String> {
    let mut out = keywords(&Flags::command());
    // The summary comes back as a dict either way.
    out.retain(|k| k != "json");
    out
}

/// The long flags of `cmd`, `help` and `version` left out.
pub fn keywords(cmd: &clap::Command) -> Vec<String> {
    cmd.get_arguments()
        .filter_map(|a| a.get_long())
        .filter(|l| *l != "help" && *l != "version")
        .map(str::to_owned)
        .collect()
}
