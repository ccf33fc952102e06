//! `jservo-plant kinematics`: JSON lines in (`{"q": [one number per joint]}`), tip and
//! Jacobian out, for a built-in youBot model or a chain from a URDF file; for a chain (which
//! knows the tip's orientation) also the orientation as a quaternion `[x, y, z, w]` and the
//! 6×n pose Jacobian (linear rows, then angular).
//!
//! Written as a function over a reader and a writer so that tests drive it without a process.

use std::io::{self, BufRead, Write};

use nalgebra::{UnitQuaternion, Vector3, Vector6};
use serde::Deserialize;

use jservo_model::chain::Chain;
use jservo_model::{JointLimit, Kinematics, Youbot, YoubotQ};

/// What the command needs of a model: its joints and its kinematics on a slice of positions.
pub trait Arm {
    /// Joint count.
    fn dof(&self) -> usize;
    /// Joint `i`'s name.
    fn joint_name(&self, i: usize) -> &str;
    /// Joint `i`'s position limits.
    fn limit(&self, i: usize) -> JointLimit;
    /// The tip, and the Jacobian's columns.
    fn tip_and_jacobian(&self, q: &[f64]) -> (Vector3<f64>, Vec<Vector3<f64>>);
    /// The tip's orientation and the pose Jacobian's columns (linear, angular), if the model
    /// knows orientations.
    fn orientation_and_pose_jacobian(
        &self,
        _q: &[f64],
    ) -> Option<(UnitQuaternion<f64>, Vec<Vector6<f64>>)> {
        None
    }
}

impl Arm for Youbot {
    fn dof(&self) -> usize {
        self.joint_names().len()
    }
    fn joint_name(&self, i: usize) -> &str {
        self.joint_names()[i]
    }
    fn limit(&self, i: usize) -> JointLimit {
        self.limits()[i]
    }
    fn tip_and_jacobian(&self, q: &[f64]) -> (Vector3<f64>, Vec<Vector3<f64>>) {
        let q = YoubotQ::from_column_slice(q);
        let j = self.jacobian(&q);
        (
            self.forward(&q),
            j.column_iter().map(|c| c.into_owned()).collect(),
        )
    }
}

impl Arm for Chain {
    fn dof(&self) -> usize {
        Chain::dof(self)
    }
    fn joint_name(&self, i: usize) -> &str {
        &self.joints[i].name
    }
    fn limit(&self, i: usize) -> JointLimit {
        self.joints[i].limit
    }
    fn tip_and_jacobian(&self, q: &[f64]) -> (Vector3<f64>, Vec<Vector3<f64>>) {
        let mut cols = vec![Vector3::zeros(); self.dof()];
        self.jacobian_into(q, &mut cols);
        (self.forward(q), cols)
    }
    fn orientation_and_pose_jacobian(
        &self,
        q: &[f64],
    ) -> Option<(UnitQuaternion<f64>, Vec<Vector6<f64>>)> {
        let mut cols = vec![Vector6::zeros(); self.dof()];
        self.pose_jacobian_into(q, &mut cols);
        Some((self.orientation(q), cols))
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    q: Vec<f64>,
}

/// Outcome of a whole input stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Summary {
    /// Lines answered with a tip and a Jacobian.
    pub ok: u64,
    /// Lines answered with an error object.
    pub failed: u64,
}

/// Why one input line was refused.
fn parse_line(model: &dyn Arm, line: &str) -> Result<Vec<f64>, String> {
    let req: Request = serde_json::from_str(line).map_err(|e| format!("invalid JSON: {e}"))?;
    let n = model.dof();
    if req.q.len() != n {
        let names: Vec<&str> = (0..n).map(|i| model.joint_name(i)).collect();
        return Err(format!(
            "\"q\" must have {n} numbers [{}], got {}",
            names.join(", "),
            req.q.len()
        ));
    }
    if let Some(i) = req.q.iter().position(|v| !v.is_finite()) {
        return Err(format!("\"q\"[{i}] is not a finite number"));
    }
    Ok(req.q)
}

/// The joints outside the model's limits: the kinematics are still computed (the maths holds
/// anywhere), but no real robot gets there.
fn outside_limits(model: &dyn Arm, q: &[f64]) -> Vec<String> {
    (0..model.dof())
        .filter_map(|i| {
            let l = model.limit(i);
            (q[i] < l.lower || q[i] > l.upper).then(|| {
                format!(
                    "joint {} = {} is outside its limits [{:.4}, {:.4}]",
                    model.joint_name(i),
                    q[i],
                    l.lower,
                    l.upper
                )
            })
        })
        .collect()
}

/// Answers every line of `input` on `output`. Blank lines are skipped. An unreadable or invalid
/// line gets an error object and the stream goes on; only a failure to write stops it.
pub fn run(model: &dyn Arm, input: impl BufRead, mut output: impl Write) -> io::Result<Summary> {
    let mut summary = Summary::default();
    for (index, line) in input.split(b'\n').enumerate() {
        let line_no = index + 1;
        let bytes = line?;
        let answer = match std::str::from_utf8(&bytes) {
            Err(_) => Err("line is not valid UTF-8".to_owned()),
            Ok(text) if text.trim().is_empty() => continue,
            Ok(text) => parse_line(model, text),
        };
        let value = match answer {
            Ok(q) => {
                summary.ok += 1;
                let (tip, cols) = model.tip_and_jacobian(&q);
                let rows: Vec<Vec<f64>> = (0..3)
                    .map(|r| cols.iter().map(|c| c[r]).collect())
                    .collect();
                let mut value =
                    serde_json::json!({ "tip": [tip.x, tip.y, tip.z], "jacobian": rows });
                if let Some((o, cols)) = model.orientation_and_pose_jacobian(&q) {
                    let rows: Vec<Vec<f64>> = (0..6)
                        .map(|r| cols.iter().map(|c| c[r]).collect())
                        .collect();
                    value["orientation"] = serde_json::json!([o.i, o.j, o.k, o.w]);
                    value["pose_jacobian"] = serde_json::json!(rows);
                }
                let warnings = outside_limits(model, &q);
                if !warnings.is_empty() {
                    value["warnings"] = serde_json::json!(warnings);
                }
                value
            }
            Err(reason) => {
                summary.failed += 1;
                serde_json::json!({ "error": reason, "line": line_no })
            }
        };
        serde_json::to_writer(&mut output, &value)?;
        output.write_all(b"\n")?;
        // Each answer as it is made: a program that keeps the pipe open (a camera model asking
        // for one tip at a time) waits for it.
        output.flush()?;
    }
    output.flush()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_joint_outside_its_limits_is_answered_with_a_warning() {
        let (v, s) =
            answer("{\"q\": [0, 0, 0, 99, 0, 0, 0, 0]}\n{\"q\": [0, 0, 0, 0, 0, 0, 0, 0]}\n");
        assert_eq!(s.ok, 2);
        let w = v[0]["warnings"].as_array().expect("a warning");
        assert_eq!(w.len(), 1);
        let text = w[0].as_str().unwrap();
        assert!(
            text.contains("arm_1") && text.contains("99") && text.contains("2.9671"),
            "{text}"
        );
        assert!(v[0]["tip"].is_array(), "still answered");
        assert!(v[1].get("warnings").is_none(), "home is inside every limit");
    }

    fn answer(input: &str) -> (Vec<serde_json::Value>, Summary) {
        let mut out = Vec::new();
        let s = run(&Youbot::paper(), input.as_bytes(), &mut out).unwrap();
        let lines = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        (lines, s)
    }

    #[test]
    fn good_and_bad_lines_are_each_answered() {
        let input = "{\"q\": [0,0,0,0,0,0,0,0]}\n\
                     not json\n\
                     \n\
                     {\"q\": [1,2,3]}\n\
                     {\"q\": [0,0,0,0,0,0,0,1e999]}\n\
                     {\"q\": [0,0,0,0,0.5,0,0,0]}";
        let (out, s) = answer(input);
        assert_eq!(s, Summary { ok: 2, failed: 3 });
        assert_eq!(out.len(), 5);
        let tip: Vec<f64> = serde_json::from_value(out[0]["tip"].clone()).unwrap();
        assert!((tip[0] - 0.143).abs() < 1e-12 && (tip[2] - 0.648).abs() < 1e-12);
        assert_eq!(out[0]["jacobian"].as_array().unwrap().len(), 3);
        assert_eq!(out[1]["line"], 2);
        assert!(out[1]["error"].as_str().unwrap().contains("invalid JSON"));
        assert_eq!(out[2]["line"], 4);
        assert!(out[2]["error"].as_str().unwrap().contains("8 numbers"));
        assert_eq!(out[3]["line"], 5);
        assert!(out[4]["tip"].is_array());
    }

    /// A chain from a description also gives the tip's orientation and the 6×n pose
    /// Jacobian, whose linear rows are the position Jacobian.
    #[test]
    fn a_chain_gives_its_orientation_and_the_pose_jacobian() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur5e.urdf");
        let description = jservo_flags::DescriptionArgs {
            robot_model: Some(path),
            tip_link: Some("tool0".into()),
            base_link: None,
        };
        let chain = description.load().unwrap().unwrap().chain;
        let mut out = Vec::new();
        let s = run(
            &chain,
            &b"{\"q\": [0, -1.57, 1.57, 0, 1.57, 0]}\n"[..],
            &mut out,
        )
        .unwrap();
        assert_eq!(s.ok, 1);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        let o: Vec<f64> = serde_json::from_value(v["orientation"].clone()).unwrap();
        assert!(
            (o.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12,
            "{o:?}"
        );
        let pose = v["pose_jacobian"].as_array().unwrap();
        assert_eq!(pose.len(), 6);
        assert_eq!(pose[0].as_array().unwrap().len(), 6);
        assert_eq!(&pose[..3], v["jacobian"].as_array().unwrap().as_slice());
        // The built-in youBot's closed form knows no orientation.
        let (v, _) = answer("{\"q\": [0, 0, 0, 0, 0, 0, 0, 0]}\n");
        assert!(v[0].get("orientation").is_none());
    }

    #[test]
    fn invalid_utf8_is_an_error_line() {
        let mut out = Vec::new();
        let s = run(&Youbot::paper(), &b"\xff\xfe\n"[..], &mut out).unwrap();
        assert_eq!(s.failed, 1);
        assert!(String::from_utf8(out).unwrap().contains("UTF-8"));
    }
}
