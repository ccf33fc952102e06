//! Command-line value parsers shared by `jservod`, `jservo-plant` and `jservo` (clap
//! `value_parser`s): numbers must be finite, vectors have exactly three components.

/// A finite number (clap's own f64 parser also takes NaN and inf).
pub fn finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("`{s}` is not a finite number")),
        Err(_) => Err(format!("`{s}` is not a number")),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsers_refuse_what_cannot_be_used() {
        assert_eq!(finite(" 2.5 "), Ok(2.5));
        for bad in ["nan", "inf", "-inf", "x", ""] {
            assert!(finite(bad).is_err(), "{bad}");
        }
        assert!(positive("0").is_err() && positive("-1").is_err() && positive("1e-9").is_ok());
        assert_eq!(vec3("1,-2,3e-1"), Ok([1.0, -2.0, 0.3]));
        for bad in ["1,2", "1,2,3,4", "1,nan,3", "a,b,c"] {
            assert!(vec3(bad).is_err(), "{bad}");
        }
    }
}
