//! The columns of a run's CSV (`jservo sim --out`), named once for the writer and the reader
//! (`jservo plot`). Every name ends with its unit (`tip_x_m`, `q_arm_1_rad`,
//! `jhat_x_arm_1_m_per_rad`); `lambda` and `trace_p` have none. `docs/data-files.md` lists them.

use serde_json::Value;

/// A joint as the columns name it: its name and its position's unit (`rad` or `m`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Joint {
    /// Its name (`arm_1`, `shoulder_pan_joint`).
    pub name: String,
    /// `rad` for a joint that turns, `m` for one that translates.
    pub unit: String,
}

/// The joints of `names` with `units`, in order.
pub fn joints(names: &[&str], units: &[&str]) -> Vec<Joint> {
    names
        .iter()
        .zip(units)
        .map(|(n, u)| Joint {
            name: (*n).to_owned(),
            unit: (*u).to_owned(),
        })
        .collect()
}

/// The joints a recording's `/jservo/config` names (recordings from before it carried the
/// units: `m` for the youBot base's translations, `rad` for every other joint).
pub fn joints_of_config(config: &Value) -> Vec<Joint> {
    let names: Vec<&str> = config["joints"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    let units: Vec<&str> = match config["joint_units"].as_array() {
        Some(a) => a.iter().filter_map(Value::as_str).collect(),
        None => names
            .iter()
            .map(|n| {
                if matches!(*n, "base_x" | "base_y") {
                    "m"
                } else {
                    "rad"
                }
            })
            .collect(),
    };
    joints(&names, &units)
}

/// The joints of a CSV's header: its `q_` columns, in order.
pub fn joints_of_header(header: &[&str]) -> Vec<Joint> {
    header
        .iter()
        .filter_map(|c| c.strip_prefix("q_"))
        .filter_map(|rest| {
            let (name, unit) = rest.rsplit_once('_')?;
            Some(Joint {
                name: name.to_owned(),
                unit: unit.to_owned(),
            })
        })
        .collect()
}

/// The time column, first in every file.
pub const TIME: &str = "t_s";
/// Fading factor (dimensionless).
pub const LAMBDA: &str = "lambda";
/// Trace of the filter's covariance (its entries mix m/m and m/rad squared: no single unit).
pub const TRACE_P: &str = "trace_p";
/// Task axes, in column order.
pub const AXES: [&str; 3] = ["x", "y", "z"];

/// The target the controller was given on `axis`, m.
pub fn target(axis: &str) -> String {
    format!("target_{axis}_m")
}

/// The tip the controller steered on (the last frame carried forward), m.
pub fn tip(axis: &str) -> String {
    format!("tip_{axis}_m")
}

/// The true error (target − true tip: no noise, no delay), m.
pub fn error(axis: &str) -> String {
    format!("error_{axis}_m")
}

/// A joint's position.
pub fn q(j: &Joint) -> String {
    format!("q_{}_{}", j.name, j.unit)
}

/// A joint's commanded rate.
pub fn rate(j: &Joint) -> String {
    format!("rate_cmd_{}_{}_per_s", j.name, j.unit)
}

/// One entry of the estimated (`jhat`) or the true (`j`) Jacobian: tip metres per unit of
/// joint `j` (`m_per_m` for a translation is dimensionless).
pub fn jacobian(which: &str, axis: &str, j: &Joint) -> String {
    format!("{which}_{axis}_{}_m_per_{}", j.name, j.unit)
}

/// The innovation on `axis` in `unit`: `m` for the anchored filters (`stkf`, `kf`, `model`),
/// `m_per_s` for the velocity-form ones (`stkf-paper`, `broyden`).
pub fn innovation(axis: &str, unit: &str) -> String {
    format!("innovation_{axis}_{unit}")
}

/// The full header for `joints`, in the order rows are written.
pub fn header(joints: &[Joint], innovation_unit: &str) -> Vec<String> {
    let mut cols = vec![TIME.to_owned()];
    for f in [target, tip, error] {
        cols.extend(AXES.map(f));
    }
    cols.extend(joints.iter().map(q));
    cols.extend(joints.iter().map(rate));
    for which in ["jhat", "j"] {
        for a in AXES {
            cols.extend(joints.iter().map(|j| jacobian(which, a, j)));
        }
    }
    cols.extend(AXES.map(|a| innovation(a, innovation_unit)));
    cols.extend([LAMBDA.to_owned(), TRACE_P.to_owned()]);
    cols
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_column_is_named_once_and_carries_its_unit() {
        let youbot = joints(
            &jservo_model::kinematics::YOUBOT_JOINT_NAMES,
            &jservo_model::kinematics::YOUBOT_JOINT_UNITS,
        );
        let h = header(&youbot, "m");
        let unique: std::collections::HashSet<&String> = h.iter().collect();
        assert_eq!(unique.len(), h.len(), "a duplicate column");
        assert_eq!(h.len(), 1 + 9 + 2 * 8 + 6 * 8 + 3 + 2);
        let names: Vec<&str> = h.iter().map(String::as_str).collect();
        assert_eq!(
            joints_of_header(&names),
            youbot,
            "the header names its joints"
        );
        for c in &h {
            let ok = c == LAMBDA
                || c == TRACE_P
                || c.ends_with("_m")
                || c.ends_with("_s")
                || c.ends_with("_rad")
                || c.ends_with("_per_m")
                || c.ends_with("_per_rad");
            assert!(ok, "{c} has no unit");
        }
        assert!(h.contains(&"q_base_x_m".to_owned()) && h.contains(&"q_arm_1_rad".to_owned()));
        assert!(h.contains(&"rate_cmd_arm_5_rad_per_s".to_owned()));
        assert!(h.contains(&"jhat_z_base_yaw_m_per_rad".to_owned()));
    }

    #[test]
    fn any_arm_names_its_columns_and_reads_them_back() {
        // The UR5e's names carry underscores of their own: the unit is the last part.
        let names = ["shoulder_pan_joint", "shoulder_lift_joint", "wrist_3_joint"];
        let ur = joints(&names, &["rad"; 3]);
        let h = header(&ur, "m_per_s");
        assert_eq!(h.len(), 1 + 9 + 2 * 3 + 6 * 3 + 3 + 2);
        assert!(h.contains(&"q_shoulder_pan_joint_rad".to_owned()));
        assert!(h.contains(&"jhat_y_wrist_3_joint_m_per_rad".to_owned()));
        let cols: Vec<&str> = h.iter().map(String::as_str).collect();
        assert_eq!(joints_of_header(&cols), ur);
        // A recording's config with units, and one from before they were written.
        let with = serde_json::json!({"joints": names, "joint_units": ["rad", "rad", "m"]});
        assert_eq!(joints_of_config(&with)[2].unit, "m");
        let old = serde_json::json!({"joints": ["base_x", "base_y", "base_yaw", "arm_1"]});
        let units: Vec<String> = joints_of_config(&old).into_iter().map(|j| j.unit).collect();
        assert_eq!(units, ["m", "m", "rad", "rad"]);
    }
}
