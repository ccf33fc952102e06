//! `jservo.Robot`: a robot's kinematics as the daemon and the simulator know it: a serial chain
//! read from URDF (the shipped ones compiled in), or the youBot's closed-form models.

use std::any::Any;
use std::path::Path;
use std::sync::Arc;

use jservo_model::chain::{Chain, ChainModel};
use jservo_model::joints::{at_joints, AtJoints, MAX_DOF};
use jservo_model::{Kinematics, ModelKind};
use nalgebra::SVector;
use numpy::{PyArray1, PyArray2, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::estimator::row_major;
use crate::shape::{array2, vector};

/// The robots shipped in `plant/robots/`: name, description, tip link.
const SHIPPED: [(&str, &str, &str); 5] = [
    (
        "ur5e",
        include_str!("../../../plant/robots/ur5e.urdf"),
        "tool0",
    ),
    (
        "panda",
        include_str!("../../../plant/robots/panda.urdf"),
        "panda_link8",
    ),
    ("fr3", jservo_flags::FR3_URDF, jservo_flags::FR3_TIP_LINK),
    (
        "planar3r",
        include_str!("../../../plant/robots/planar3r.urdf"),
        "tool",
    ),
    (
        "youbot",
        include_str!("../../../plant/robots/youbot.urdf"),
        "tip_link",
    ),
];

/// A tip position and, if the model has orientations, its rotation matrix.
type Pose<'py> = (Bound<'py, PyArray1<f64>>, Option<Bound<'py, PyArray2<f64>>>);

/// What the Python class needs of an `N`-joint model.
trait Dyn: Send + Sync {
    fn forward(&self, q: &[f64]) -> (Vec<f64>, Option<Vec<f64>>);
    fn jacobian(&self, q: &[f64], pose: bool) -> Option<Vec<f64>>;
    fn any(&self) -> &dyn Any;
}

struct Kin<const N: usize>(Arc<dyn Kinematics<N>>);

impl<const N: usize> Dyn for Kin<N> {
    fn forward(&self, q: &[f64]) -> (Vec<f64>, Option<Vec<f64>>) {
        let q = SVector::<f64, N>::from_column_slice(q);
        let p = self.0.forward(&q).as_slice().to_vec();
        let r = self
            .0
            .orientation(&q)
            .map(|o| row_major(o.to_rotation_matrix().matrix()));
        (p, r)
    }
    fn jacobian(&self, q: &[f64], pose: bool) -> Option<Vec<f64>> {
        let q = SVector::<f64, N>::from_column_slice(q);
        let mut out = row_major(&self.0.jacobian(&q));
        if pose {
            out.extend(row_major(&self.0.angular_jacobian(&q)?));
        }
        Some(out)
    }
    fn any(&self) -> &dyn Any {
        self
    }
}

/// A robot's kinematics: forward kinematics, Jacobians, joints and limits.
#[pyclass(module = "jservo._jservo", name = "Robot", frozen)]
pub struct Robot {
    kin: Box<dyn Dyn>,
    name: String,
    joints: Vec<String>,
    units: Vec<&'static str>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    velocity: Vec<f64>,
}

struct FromChain(Chain, String);

impl AtJoints for FromChain {
    type Output = Robot;
    fn at<const N: usize>(self) -> Robot {
        let model = ChainModel::<N>::new(self.0, &self.1).expect("N is the chain's joint count");
        Robot::of::<N>(Arc::new(model), self.1)
    }
}

impl Robot {
    fn of<const N: usize>(kin: Arc<dyn Kinematics<N>>, name: String) -> Robot {
        let limits = kin.limits();
        Robot {
            name,
            joints: kin.joint_names().iter().map(|n| (*n).to_owned()).collect(),
            units: kin.joint_units().to_vec(),
            lower: limits.iter().map(|l| l.lower).collect(),
            upper: limits.iter().map(|l| l.upper).collect(),
            velocity: kin.velocity_limits().to_vec(),
            kin: Box::new(Kin(kin)),
        }
    }

    fn from_chain(chain: Chain, name: String) -> PyResult<Robot> {
        if !(1..=MAX_DOF).contains(&chain.dof()) {
            return Err(PyValueError::new_err(format!(
                "the chain from {} to {} has {} joints; 1 to {MAX_DOF} are supported",
                chain.base,
                chain.tip,
                chain.dof()
            )));
        }
        Ok(at_joints(chain.dof(), FromChain(chain, name)).expect("checked the count"))
    }

    /// The joint count.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The robot's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The model at its own joint count (`N` must be [`Robot::dof`]).
    pub fn kinematics<const N: usize>(&self) -> Result<Arc<dyn Kinematics<N>>, String> {
        self.kin
            .any()
            .downcast_ref::<Kin<N>>()
            .map(|k| Arc::clone(&k.0))
            .ok_or_else(|| format!("{} has {} joints, not {N}", self.name, self.dof()))
    }

    fn q(&self, q: &PyReadonlyArray1<'_, f64>) -> PyResult<Vec<f64>> {
        vector(q, "q", self.dof())
    }
}

#[pymethods]
impl Robot {
    /// The chain of the URDF file `path` from `base` (default: its root link) to `tip`.
    #[staticmethod]
    #[pyo3(signature = (path, tip, base=None))]
    fn from_urdf(path: std::path::PathBuf, tip: &str, base: Option<&str>) -> PyResult<Robot> {
        let chain = jservo_urdf::chain_from_file(Path::new(&path), base, tip)
            .map_err(|e| PyValueError::new_err(format!("{}: {e}", path.display())))?;
        let name = path
            .file_stem()
            .map_or("robot".to_owned(), |s| s.to_string_lossy().into_owned());
        Robot::from_chain(chain, name)
    }

    /// A robot shipped with jservo (see `shipped_robots()`), to its usual tip link unless
    /// `tip` names another.
    #[staticmethod]
    #[pyo3(signature = (name, tip=None))]
    fn shipped(name: &str, tip: Option<&str>) -> PyResult<Robot> {
        let Some((_, xml, default_tip)) = SHIPPED.iter().find(|(n, ..)| *n == name) else {
            return Err(PyValueError::new_err(format!(
                "no shipped robot `{name}`; shipped: {}",
                shipped_robots().join(", ")
            )));
        };
        let chain = jservo_urdf::chain_from_str(xml, None, tip.unwrap_or(default_tip))
            .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))?;
        Robot::from_chain(chain, name.to_owned())
    }

    /// The youBot's closed-form models: `youbot-paper` (the paper's, the simulator's default)
    /// or `youbot` (the URDF chain). Position only: no orientations.
    #[staticmethod]
    #[pyo3(signature = (model="youbot-paper"))]
    fn youbot(model: &str) -> PyResult<Robot> {
        let kind = model
            .parse::<ModelKind>()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Robot::of::<{ jservo_model::YOUBOT_DOF }>(
            Arc::new(kind.build()),
            kind.as_str().to_owned(),
        ))
    }

    /// The tip's position (3,) and rotation matrix (3, 3) at the joints `q` (the rotation is
    /// None for a model without orientations).
    fn fk<'py>(&self, py: Python<'py>, q: PyReadonlyArray1<'_, f64>) -> PyResult<Pose<'py>> {
        let (p, r) = self.kin.forward(&self.q(&q)?);
        let r = r.map(|r| array2(py, r, 3, 3)).transpose()?;
        Ok((PyArray1::from_vec(py, p), r))
    }

    /// The tip's Jacobian at `q`: `task="position"`, (3, n); `"pose"`, (6, n), the linear rows
    /// over the angular ones (geometric, in the base frame).
    #[pyo3(signature = (q, task="position"))]
    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        q: PyReadonlyArray1<'_, f64>,
        task: &str,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let pose = match task {
            "position" => false,
            "pose" => true,
            other => {
                return Err(PyValueError::new_err(format!(
                    "task must be \"position\" or \"pose\", got {other:?}"
                )))
            }
        };
        let j = self.kin.jacobian(&self.q(&q)?, pose).ok_or_else(|| {
            PyValueError::new_err(format!(
                "{} has no orientations: use task=\"position\"",
                self.name
            ))
        })?;
        array2(py, j, if pose { 6 } else { 3 }, self.dof())
    }

    /// The joints' position limits (`lower`, `upper`, ±inf where none) and speed limits
    /// (`velocity`), each (n,), in rad or m.
    #[getter]
    fn limits<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("lower", PyArray1::from_vec(py, self.lower.clone()))?;
        out.set_item("upper", PyArray1::from_vec(py, self.upper.clone()))?;
        out.set_item("velocity", PyArray1::from_vec(py, self.velocity.clone()))?;
        Ok(out)
    }

    #[getter(name)]
    fn py_name(&self) -> &str {
        &self.name
    }

    /// The joints' names, base to tip.
    #[getter]
    fn joints(&self) -> Vec<String> {
        self.joints.clone()
    }

    /// Each joint's unit, `rad` or `m`.
    #[getter]
    fn units(&self) -> Vec<&'static str> {
        self.units.clone()
    }

    #[getter(dof)]
    fn py_dof(&self) -> usize {
        self.dof()
    }

    fn __repr__(&self) -> String {
        format!("Robot({:?}, {} joints)", self.name, self.dof())
    }
}

/// The names `Robot.shipped` knows.
#[pyfunction]
pub fn shipped_robots() -> Vec<&'static str> {
    SHIPPED.iter().map(|(n, ..)| *n).collect()
}
