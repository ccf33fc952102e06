//! The extension module `jservo._jservo` of the Python package `jservo` (`python/jservo/`):
//! the core's estimators, robots and the simulator, and the CLI's link to a daemon, bound
//! with PyO3. Nothing here computes what the Rust crates compute: it converts, checks shapes
//! and dispatches on sizes.

mod estimator;
mod live;
mod recording;
mod robot;
mod shape;
mod sim;

use jservo_client::command::{Exit, UsageError};
use jservo_wire::exit;
use pyo3::create_exception;
use pyo3::exceptions::{PyConnectionError, PyException, PyTimeoutError, PyTypeError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    _jservo,
    JservoError,
    PyException,
    "A failure jservo reports."
);
create_exception!(
    _jservo,
    Rejected,
    JservoError,
    "The daemon refused a request; the message is its reason."
);
create_exception!(
    _jservo,
    Overtaken,
    JservoError,
    "Another command set a new goal before this one was reached."
);
create_exception!(
    _jservo,
    NotReached,
    JservoError,
    "The daemon reports the goal is not being reached; the message names the likely cause."
);

/// A flag parser's refusal: an unknown flag is a `TypeError` (as an unknown keyword is in
/// Python), a refused value a `ValueError`, both with clap's message.
pub(crate) fn clap_error(e: clap::Error) -> PyErr {
    let text = e.render().to_string();
    // The command line's pointer to `--help` means nothing to a Python caller.
    let text = text
        .lines()
        .filter(|l| !l.starts_with("For more information"))
        .collect::<Vec<_>>()
        .join("\n");
    let text = text.trim_end().trim_start_matches("error: ").to_owned();
    match e.kind() {
        clap::error::ErrorKind::UnknownArgument => PyTypeError::new_err(text),
        _ => PyValueError::new_err(text),
    }
}

/// A command's failure as the Python exception that fits: usage errors are `ValueError`, no
/// daemon is `ConnectionError`, a timeout `TimeoutError`, the rest `jservo.JservoError`.
pub(crate) fn anyhow_error(e: anyhow::Error) -> PyErr {
    if let Some(u) = e.downcast_ref::<UsageError>() {
        return PyValueError::new_err(u.to_string());
    }
    if let Some(x) = e.downcast_ref::<Exit>() {
        let m = x.message.clone();
        return match x.code {
            exit::NO_DAEMON => PyConnectionError::new_err(m),
            exit::TIMEOUT => PyTimeoutError::new_err(m),
            exit::OVERTAKEN => Overtaken::new_err(m),
            exit::NOT_REACHED => NotReached::new_err(m),
            exit::FAILED => Rejected::new_err(m),
            _ => JservoError::new_err(m),
        };
    }
    JservoError::new_err(format!("{e:#}"))
}

#[pymodule]
fn _jservo(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<estimator::PyEstimator>()?;
    m.add_class::<robot::Robot>()?;
    m.add_class::<live::PyLink>()?;
    m.add_function(wrap_pyfunction!(sim::sim, m)?)?;
    m.add_function(wrap_pyfunction!(recording::read_channels, m)?)?;
    m.add_function(wrap_pyfunction!(recording::replay, m)?)?;
    m.add_function(wrap_pyfunction!(sim::sim_keywords, m)?)?;
    m.add_function(wrap_pyfunction!(robot::shipped_robots, m)?)?;
    m.add_function(wrap_pyfunction!(estimator_keywords, m)?)?;
    m.add_function(wrap_pyfunction!(live::track_keywords, m)?)?;
    m.add_function(wrap_pyfunction!(live::quat_from_rpy, m)?)?;
    m.add("JservoError", py.get_type::<JservoError>())?;
    m.add("Rejected", py.get_type::<Rejected>())?;
    m.add("Overtaken", py.get_type::<Overtaken>())?;
    m.add("NotReached", py.get_type::<NotReached>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}

/// The keywords `Estimator` takes besides its own: the daemon's estimator flags.
#[pyfunction]
fn estimator_keywords() -> Vec<&'static str> {
    estimator::SETTINGS.to_vec()
}
