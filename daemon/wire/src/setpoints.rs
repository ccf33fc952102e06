//! The setpoint lines `jservo stream` reads from its input, one per line: `X,Y,Z[,VX,VY,VZ]`
//! or `{"p": [x, y, z], "v": [vx, vy, vz]}`. Read with a bound ([`MAX_LINE`]); a line that
//! is not a setpoint (too long, not UTF-8, not numbers, not finite) is an error of its own
//! and the lines after it are read as usual.

use std::io::BufRead;

/// A setpoint and its velocity.
type Setpoint = ([f64; 3], [f64; 3]);

/// One line as a setpoint: `X,Y,Z[,VX,VY,VZ]` or `{"p": [..], "v": [..]}`. `Ok(None)`: a
/// blank line or a comment.
pub fn parse_line(line: &str) -> Result<Option<Setpoint>, String> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    let numbers: Vec<f64> = if line.starts_with('{') {
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| format!("not JSON: {e}"))?;
        check_keys(&v)?;
        let mut p = json_numbers(&v, "p", 3)?.ok_or("a JSON setpoint needs \"p\": [x, y, z]")?;
        p.extend(json_numbers(&v, "v", 3)?.unwrap_or(vec![0.0; 3]));
        p
    } else {
        csv_numbers(line)?
    };
    let numbers = match numbers.len() {
        3 => [&numbers[..], &[0.0; 3]].concat(),
        6 => numbers,
        n => return Err(format!("{n} numbers: expected X,Y,Z or X,Y,Z,VX,VY,VZ")),
    };
    if !numbers.iter().all(|x| x.is_finite()) {
        return Err("every number must be finite".into());
    }
    Ok(Some((
        [numbers[0], numbers[1], numbers[2]],
        [numbers[3], numbers[4], numbers[5]],
    )))
}

/// A JSON setpoint holds `p` and optionally `v`, nothing else: a key this parser would ignore
/// is refused, so a typo or an orientation is not silently dropped.
fn check_keys(v: &serde_json::Value) -> Result<(), String> {
    let obj = v
        .as_object()
        .ok_or("a JSON setpoint is an object: {\"p\": [x, y, z]}")?;
    for key in obj.keys() {
        match key.as_str() {
            "p" | "v" => {}
            "rpy" | "quat" | "q" | "orientation" => {
                return Err(format!(
                    "\"{key}\": a stream sets the position only (p, and its velocity v); turn \
                     the tip with `jservo goto --rpy` or `--quat`"
                ))
            }
            other => {
                return Err(format!(
                    "unknown key \"{other}\": a JSON setpoint has \"p\" and optionally \"v\""
                ))
            }
        }
    }
    Ok(())
}

/// The comma-separated numbers of `line`.
pub fn csv_numbers(line: &str) -> Result<Vec<f64>, String> {
    line.split(',')
        .map(|f| {
            f.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{}` is not a number", f.trim()))
        })
        .collect()
}

/// The array of `n` numbers under `key` of the JSON object `v` (None: no such key).
pub fn json_numbers(
    v: &serde_json::Value,
    key: &str,
    n: usize,
) -> Result<Option<Vec<f64>>, String> {
    let Some(a) = v.get(key) else {
        return Ok(None);
    };
    let a = a
        .as_array()
        .filter(|a| a.len() == n)
        .ok_or(format!("\"{key}\" must be an array of {n} numbers"))?;
    a.iter()
        .map(|x| x.as_f64().ok_or(format!("\"{key}\" holds a non-number")))
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

/// The longest line `stream` takes, bytes (a setpoint in JSON is under 200).
pub const MAX_LINE: usize = 4096;

/// The next line of `input` (without its newline), or why it cannot be one: longer than
/// [`MAX_LINE`] (the rest of it is skipped) or not UTF-8. `None` at the end of the input. The
/// input's own read errors end it.
pub fn next_line(
    input: &mut impl BufRead,
    buf: &mut Vec<u8>,
) -> std::io::Result<Option<Result<String, String>>> {
    use std::io::Read;
    buf.clear();
    let n = input
        .by_ref()
        .take(MAX_LINE as u64 + 1)
        .read_until(b'\n', buf)?;
    if n == 0 {
        return Ok(None);
    }
    let ended = buf.last() == Some(&b'\n');
    if ended {
        buf.pop();
    }
    if buf.len() > MAX_LINE {
        // Skip to the end of this line.
        let mut rest = Vec::new();
        if !ended {
            loop {
                rest.clear();
                let k = input.by_ref().take(1 << 16).read_until(b'\n', &mut rest)?;
                if k == 0 || rest.last() == Some(&b'\n') {
                    break;
                }
            }
        }
        return Ok(Some(Err(format!(
            "longer than {MAX_LINE} bytes: not a setpoint"
        ))));
    }
    if buf.last() == Some(&b'\r') {
        buf.pop();
    }
    Ok(Some(match std::str::from_utf8(buf) {
        Ok(t) => Ok(t.to_owned()),
        Err(e) => Err(format!(
            "not UTF-8 text (byte {} is not)",
            e.valid_up_to() + 1
        )),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_parse_as_csv_or_json_and_bad_ones_say_why() {
        assert_eq!(
            parse_line("1, 0.75, 0.25"),
            Ok(Some(([1.0, 0.75, 0.25], [0.0; 3])))
        );
        assert_eq!(
            parse_line("1,0,0.3,0.1,0,0"),
            Ok(Some(([1.0, 0.0, 0.3], [0.1, 0.0, 0.0])))
        );
        assert_eq!(
            parse_line(r#"{"p": [1, 0, 0.3], "v": [0, 0.2, 0]}"#),
            Ok(Some(([1.0, 0.0, 0.3], [0.0, 0.2, 0.0])))
        );
        assert_eq!(parse_line("  # a comment"), Ok(None));
        assert_eq!(parse_line(""), Ok(None));
        for (bad, why) in [
            ("1,2", "2 numbers"),
            ("1,x,3", "`x` is not a number"),
            ("1,2,NaN", "finite"),
            (r#"{"v": [0, 0, 0]}"#, "needs \"p\""),
            (r#"{"p": [1, 2]}"#, "array of 3 numbers"),
            ("{not json", "not JSON"),
            (r#"{"p": [1, 0, 0.3], "rpy": [0, 0, 1]}"#, "position only"),
            (r#"{"p": [1, 0, 0.3], "quat": [0, 0, 0, 1]}"#, "goto --rpy"),
            (
                r#"{"p": [1, 0, 0.3], "vel": [0, 0, 0]}"#,
                "unknown key \"vel\"",
            ),
        ] {
            let e = parse_line(bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    /// A line that is not UTF-8, or too long, is refused by itself: the lines after it are
    /// read as usual (one such line used to end the stream).
    #[test]
    fn bad_lines_are_refused_and_the_stream_goes_on() {
        let mut input: Vec<u8> = b"1,0,0.3\n".to_vec();
        input.extend_from_slice(&[0xff, 0xfe, b'\n']);
        input.extend(std::iter::repeat_n(b'9', 10_000));
        input.extend_from_slice(b"\n0.5,0,0.3\r\nlast");
        let mut r = std::io::BufReader::new(&input[..]);
        let mut buf = Vec::new();
        let mut got = Vec::new();
        while let Some(l) = next_line(&mut r, &mut buf).unwrap() {
            got.push(l);
        }
        assert_eq!(got.len(), 5, "{got:?}");
        assert_eq!(got[0].as_deref(), Ok("1,0,0.3"));
        assert!(got[1].as_ref().unwrap_err().contains("not UTF-8"));
        assert!(got[2].as_ref().unwrap_err().contains("longer than 4096"));
        assert_eq!(got[3].as_deref(), Ok("0.5,0,0.3"));
        assert_eq!(got[4].as_deref(), Ok("last"));
    }
}
