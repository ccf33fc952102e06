//! The columns of a run's CSV (`jservo sim --out`), named once for the writer and the reader
//! (`jservo plot`). Every name ends with its unit (`tip_x_m`, `q_arm_1_rad`,
//! `jhat_x_arm_1_m_per_rad`); `lambda` and `trace_p` have none. `docs/data-files.md` lists them.

use jservo_model::kinematics::{YOUBOT_JOINT_NAMES, YOUBOT_JOINT_UNITS};
use jservo_model::YOUBOT_DOF;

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

/// Joint `i`'s position.
pub fn q(i: usize) -> String {
    format!("q_{}_{}", YOUBOT_JOINT_NAMES[i], YOUBOT_JOINT_UNITS[i])
}

/// Joint `i`'s commanded rate.
pub fn rate(i: usize) -> String {
    format!(
        "rate_cmd_{}_{}_per_s",
        YOUBOT_JOINT_NAMES[i], YOUBOT_JOINT_UNITS[i]
    )
}

/// One entry of the estimated (`jhat`) or the true (`j`) Jacobian: tip metres per unit of joint
/// `i` (`m_per_m` for the base's translations is dimensionless).
pub fn jacobian(which: &str, axis: &str, i: usize) -> String {
    format!(
        "{which}_{axis}_{}_m_per_{}",
        YOUBOT_JOINT_NAMES[i], YOUBOT_JOINT_UNITS[i]
    )
}

/// The innovation on `axis` in `unit`: `m` for the anchored filters (`stkf`, `kf`, `model`),
/// `m_per_s` for the velocity-form ones (`stkf-paper`, `broyden`).
pub fn innovation(axis: &str, unit: &str) -> String {
    format!("innovation_{axis}_{unit}")
}

/// The full header, in the order rows are written.
pub fn header(innovation_unit: &str) -> Vec<String> {
    let mut cols = vec![TIME.to_owned()];
    for f in [target, tip, error] {
        cols.extend(AXES.map(f));
    }
    cols.extend((0..YOUBOT_DOF).map(q));
    cols.extend((0..YOUBOT_DOF).map(rate));
    for which in ["jhat", "j"] {
        for a in AXES {
            cols.extend((0..YOUBOT_DOF).map(|i| jacobian(which, a, i)));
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
        let h = header("m");
        let unique: std::collections::HashSet<&String> = h.iter().collect();
        assert_eq!(unique.len(), h.len(), "a duplicate column");
        assert_eq!(h.len(), 1 + 9 + 2 * YOUBOT_DOF + 6 * YOUBOT_DOF + 3 + 2);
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
}
