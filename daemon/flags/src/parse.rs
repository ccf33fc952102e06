//! The value parsers every flag uses, one per kind of value: numbers must be finite, vectors
//! have exactly three components, gains are in the controller's range, names are one of a
//! closed list (shown in `--help` and in the error). Every physical quantity a user types has
//! one bound, defined here: positions and offsets ([`MAX_DISTANCE_M`]), durations and
//! timeouts ([`MAX_SECONDS`]), rates ([`MAX_RATE_HZ`]).

use clap::builder::{PossibleValuesParser, TypedValueParser};
use jservo_core::controller::MAX_KP;
use jservo_core::singularity::SingularityBand;

/// A finite number (clap's own f64 parser also takes NaN and inf).
pub fn finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("`{s}` is not a finite number")),
        Err(_) => Err(format!("`{s}` is not a number")),
    }
}

/// A sensor timeout, ms: 0 (never) or 100 to 60 000.
pub fn sensor_timeout_ms(s: &str) -> Result<u64, String> {
    match s.trim().parse::<u64>() {
        Ok(v) if v == 0 || (100..=60_000).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` must be 0 (never) or 100 to 60000 ms")),
    }
}

/// A finite number from `lo` to `hi`.
pub fn in_range(s: &str, lo: f64, hi: f64) -> Result<f64, String> {
    let v = finite(s)?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("`{s}` must be from {lo} to {hi}"))
    }
}

/// A finite number > 0.
pub fn positive(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("`{s}` must be > 0"))
    }
}

/// The farthest a position or offset may be from its frame's origin, m: far past any robot's
/// reach (the workspace refuses targets much nearer), near enough that every figure derived
/// from it prints as a number a person can read.
pub const MAX_DISTANCE_M: f64 = 1000.0;

/// Longest duration or timeout any flag accepts, seconds (~116 days): a bound, so that no
/// value a user can type overflows a clock.
pub const MAX_SECONDS: f64 = 1e7;

/// The fastest rate any flag accepts, Hz.
pub const MAX_RATE_HZ: f64 = 1e5;
/// The slowest rate any flag accepts, Hz (one a quarter of an hour: a period must fit a
/// clock, and no setpoint stream is slower).
pub const MIN_RATE_HZ: f64 = 1e-3;

/// A coordinate, m: finite, within ±[`MAX_DISTANCE_M`].
pub fn coordinate(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v.abs() <= MAX_DISTANCE_M {
        Ok(v)
    } else {
        Err(format!(
            "`{s}` is more than {MAX_DISTANCE_M} m from the origin"
        ))
    }
}

/// A position or offset `X,Y,Z`, m: each within ±[`MAX_DISTANCE_M`].
pub fn position(s: &str) -> Result<[f64; 3], String> {
    let v = vec3(s)?;
    for c in v {
        coordinate(&num(c))?;
    }
    Ok(v)
}

/// A duration in seconds: finite, > 0 and <= [`MAX_SECONDS`].
pub fn seconds(s: &str) -> Result<f64, String> {
    let v = positive(s)?;
    if v <= MAX_SECONDS {
        Ok(v)
    } else {
        Err(format!("`{s}` is longer than {MAX_SECONDS} s"))
    }
}

/// A rate, Hz: within [`MIN_RATE_HZ`]..=[`MAX_RATE_HZ`].
pub fn rate_hz(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "`{s}` must be within {MIN_RATE_HZ}..={MAX_RATE_HZ} Hz"
        ))
    }
}

/// A finite number >= 0.
pub fn non_negative(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("`{s}` must be >= 0"))
    }
}

/// An excitation length, seconds: 0..=`excitation::MAX_S`.
pub fn excite_seconds(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    let max = jservo_core::excitation::MAX_S;
    if (0.0..=max).contains(&v) {
        Ok(v)
    } else {
        Err(format!("`{s}` must be within 0..={max} s"))
    }
}

/// A finite number >= 1.
pub fn at_least_one(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v >= 1.0 {
        Ok(v)
    } else {
        Err(format!("`{s}` must be >= 1"))
    }
}

/// A value that is either given or estimated by the program.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setting {
    /// The program estimates it.
    Auto,
    /// As given.
    Fixed(f64),
}

impl std::fmt::Display for Setting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Setting::Auto => f.write_str("auto"),
            Setting::Fixed(v) => f.write_str(&num(*v)),
        }
    }
}

/// `auto`, or a finite number > 0.
pub fn positive_or_auto(s: &str) -> Result<Setting, String> {
    if s.trim() == "auto" {
        Ok(Setting::Auto)
    } else {
        positive(s).map(Setting::Fixed)
    }
}

/// `HOST:PORT` (a port number, 0 = any free port).
pub fn host_port(s: &str) -> Result<String, String> {
    let (host, port) = s
        .rsplit_once(':')
        .ok_or_else(|| format!("expected HOST:PORT (e.g. 127.0.0.1:8765), got `{s}`"))?;
    if host.is_empty() {
        return Err(format!("`{s}` names no host (e.g. 127.0.0.1:8765)"));
    }
    port.parse::<u16>()
        .map_err(|_| format!("`{port}` is not a port number (0..=65535)"))?;
    Ok(s.to_owned())
}

/// A robot's address, `HOST` or `HOST:PORT`, as `HOST:PORT` with `default_port` where none
/// is given (an IPv6 address in brackets, `[::1]:1337`, or bare).
pub fn robot_address(s: &str, default_port: u16) -> Result<String, String> {
    if s.is_empty() || s.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(format!(
            "`{s}` is not an address: HOST or HOST:PORT (e.g. 172.16.0.2)"
        ));
    }
    if s.parse::<std::net::Ipv6Addr>().is_ok() {
        return Ok(format!("[{s}]:{default_port}"));
    }
    match s.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && (!host.contains(':') || host.ends_with(']')) => {
            port.parse::<u16>()
                .map_err(|_| format!("`{port}` is not a port number (0..=65535)"))?;
            Ok(s.to_owned())
        }
        Some(_) => Err(format!("`{s}` is not HOST or HOST:PORT")),
        None => Ok(format!("{s}:{default_port}")),
    }
}

/// A length along a tool, m: finite, at most 1 m either way.
pub fn tool_offset(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v.abs() <= 1.0 {
        Ok(v)
    } else {
        Err(format!(
            "`{s}` m is longer than any tool: at most 1 m either way"
        ))
    }
}

/// A Unix group's name as `groupadd` takes it: 1 to 32 of a-z, 0-9, `_` and `-`, not starting
/// with `-` (whether the group exists is the daemon's to check: it is the one that uses it).
pub fn group_name(s: &str) -> Result<String, String> {
    let ok = !s.is_empty()
        && s.len() <= 32
        && !s.starts_with('-')
        && s.bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-');
    if ok {
        Ok(s.to_owned())
    } else {
        Err(format!(
            "`{s}` is not a group name (1 to 32 of a-z, 0-9, `_` and `-`, not starting with `-`)"
        ))
    }
}

/// `on` or `off` (also `true`/`false`, as a config file may say it).
pub fn on_off(s: &str) -> Result<bool, String> {
    match s {
        "on" | "true" => Ok(true),
        "off" | "false" => Ok(false),
        _ => Err(format!("`{s}` is neither on nor off")),
    }
}

/// `X,Y,Z`: three finite numbers.
pub fn vec3(s: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 3 {
        return Err(format!("expected X,Y,Z (three numbers), got `{s}`"));
    }
    let mut v = [0.0; 3];
    for (slot, part) in v.iter_mut().zip(parts) {
        *slot = finite(part)?;
    }
    Ok(v)
}

/// A singularity band: `SLOW,HALT` (values of σ_min, `0 < HALT`, `2·HALT <= SLOW`) or `off`.
pub fn singularity_band(s: &str) -> Result<SingularityBand, String> {
    if s.trim() == "off" {
        return Ok(SingularityBand::OFF);
    }
    let Some((slow, halt)) = s.split_once(',') else {
        return Err(format!(
            "expected SLOW,HALT (two numbers) or `off`, got `{s}`"
        ));
    };
    let band = SingularityBand {
        slow: finite(slow)?,
        halt: finite(halt)?,
    };
    band.validate().map_err(|e| e.to_string())?;
    if band.is_off() {
        return Err("a band of 0,0 is `off`: say so".into());
    }
    Ok(band)
}

/// Proportional gains: `K` (every axis) or `KX,KY,KZ`, each > 0 and <= the controller's limit.
pub fn gains(s: &str) -> Result<[f64; 3], String> {
    let v = if s.contains(',') {
        vec3(s)?
    } else {
        [finite(s)?; 3]
    };
    if v.iter().all(|k| *k > 0.0 && *k <= MAX_KP) {
        Ok(v)
    } else {
        Err(format!("gains must be > 0 and <= {MAX_KP} 1/s, got `{s}`"))
    }
}

/// One of `names`, parsed into `T` (clap lists the names in `--help` and in the error).
pub fn named<T>(names: &'static [&'static str]) -> impl TypedValueParser<Value = T>
where
    T: std::str::FromStr + Clone + Send + Sync + 'static,
    T::Err: std::fmt::Debug,
{
    PossibleValuesParser::new(names).map(|s| s.parse::<T>().expect("a listed name parses"))
}

/// A comma-separated list of joint values (rad or m), 1 to [`jservo_model::joints::MAX_DOF`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointList(pub Vec<f64>);

impl std::fmt::Display for JointList {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let words: Vec<String> = self.0.iter().map(|v| num(*v)).collect();
        f.write_str(&words.join(","))
    }
}

/// `Q1,Q2,...`: 1 to [`jservo_model::joints::MAX_DOF`] finite numbers.
pub fn joint_list(s: &str) -> Result<JointList, String> {
    let v = s
        .split(',')
        .map(finite)
        .collect::<Result<Vec<f64>, String>>()?;
    let most = jservo_model::joints::MAX_DOF;
    if v.is_empty() || v.len() > most {
        return Err(format!(
            "expected 1 to {most} comma-separated numbers, got `{s}`"
        ));
    }
    Ok(JointList(v))
}

/// `v` as a flag value: the shortest text that parses back to the same number.
pub fn num(v: f64) -> String {
    v.to_string()
}

/// `[x, y, z]` as `X,Y,Z`.
pub fn num3(v: &[f64; 3]) -> String {
    v.map(num).join(",")
}

/// A swing's amplitude: finite, 0..=1.5 rad (short of the chart's edge at π either way).
pub fn swing(s: &str) -> Result<f64, String> {
    let a = finite(s)?;
    if (0.0..=1.5).contains(&a) {
        Ok(a)
    } else {
        Err(format!("a swing of 0 to 1.5 rad, got {a}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_address_gets_its_default_port() {
        let a = |s| robot_address(s, 1337);
        assert_eq!(a("172.16.0.2").as_deref(), Ok("172.16.0.2:1337"));
        assert_eq!(a("fr3.local:1400").as_deref(), Ok("fr3.local:1400"));
        assert_eq!(a("::1").as_deref(), Ok("[::1]:1337"));
        assert_eq!(a("[::1]:9").as_deref(), Ok("[::1]:9"));
        for bad in [
            "",
            "a b",
            "host:port",
            "1.2.3.4:70000",
            ":1337",
            "fe80::1:x:",
        ] {
            assert!(a(bad).is_err(), "{bad}");
        }
        assert_eq!(tool_offset("0.107"), Ok(0.107));
        assert!(tool_offset("2").is_err() && tool_offset("nan").is_err());
    }

    #[test]
    fn parsers_refuse_what_cannot_be_used() {
        assert_eq!(finite(" 2.5 "), Ok(2.5));
        for bad in ["nan", "inf", "-inf", "x", ""] {
            assert!(finite(bad).is_err(), "{bad}");
        }
        assert!(positive("0").is_err() && positive("-1").is_err() && positive("1e-9").is_ok());
        assert!(non_negative("-1e-9").is_err() && non_negative("0").is_ok());
        assert_eq!(vec3("1,-2,3e-1"), Ok([1.0, -2.0, 0.3]));
        for bad in ["1,2", "1,2,3,4", "1,nan,3", "a,b,c"] {
            assert!(vec3(bad).is_err(), "{bad}");
        }
        assert_eq!(gains("2"), Ok([2.0; 3]));
        assert_eq!(gains("1,2,3"), Ok([1.0, 2.0, 3.0]));
        for bad in ["0", "-1", "1,2", "1e9", "1,inf,1"] {
            assert!(gains(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn numbers_round_trip_through_their_flag_text() {
        for v in [0.1, 1e-4, -30.0, 1.0 / 3.0, 5e-324, 1e300] {
            assert_eq!(finite(&num(v)), Ok(v));
        }
        assert_eq!(vec3(&num3(&[0.1, -0.2, 1e-9])), Ok([0.1, -0.2, 1e-9]));
    }
}
