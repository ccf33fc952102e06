//! `--config FILE`: flags from a TOML file. The keys are exactly the flags' long names
//! (`rate = 500`, `noise-m = 1e-4`, `goto = [1, 0.75, 0.25]` or `goto = "1,0.75,0.25"`,
//! `no-rt = true`); values go through the same parsers as on the command line, and flags given
//! on the command line win over the file.
//!
//! One file can describe a whole setup: each process takes its own keys and leaves the other
//! process's (a plant key in `jservod --config`), but a key no jservo process knows is an error
//! naming the key and the file, as is a value its flag refuses.

use std::ffi::OsString;
use std::path::Path;

use clap::error::ErrorKind;
use clap::{ArgAction, Args, Command, FromArgMatches};

use crate::args::{
    ControlArgs, DaemonArgs, DdsArgs, FrankaLinkArgs, PlantArgs, PlantProcessArgs, PlantRos2Args,
    Ros2BridgeArgs, SharedArgs, UpArgs,
};

/// The long names of `cmd`'s arguments (without `help` and `version`).
fn keys(cmd: &Command) -> Vec<String> {
    cmd.get_arguments()
        .filter_map(|a| a.get_long())
        .filter(|l| *l != "help" && *l != "version")
        .map(str::to_owned)
        .collect()
}

fn command_of<A: Args>(name: &'static str) -> Command {
    A::augment_args(Command::new(name))
}

/// Every key any jservo process accepts in a config file.
pub fn all_keys() -> Vec<String> {
    // `jservo up` holds every plant's and the daemon's keys; the bridge has some of its own.
    let mut all = keys(&command_of::<UpArgs>("up"));
    for k in keys(&command_of::<Ros2BridgeArgs>("bridge")) {
        if !all.contains(&k) {
            all.push(k);
        }
    }
    all
}

/// The defaults of an argument group: what an empty command line gives (so a default is
/// written once, in the flag's declaration).
pub fn defaults_of<A: Args + FromArgMatches>() -> A {
    let m = command_of::<A>("defaults")
        .try_get_matches_from(["defaults"])
        .expect("every flag has a default or is optional");
    A::from_arg_matches(&m).expect("defaults parse")
}

fn error(msg: String) -> clap::Error {
    clap::Error::raw(ErrorKind::ValueValidation, format!("{msg}\n"))
}

/// A TOML value as the text its flag takes (`None`: a `false` switch, i.e. leave it off).
fn flag_value(v: &toml::Value) -> Result<Option<String>, String> {
    use toml::Value;
    let scalar = |v: &Value| match v {
        Value::String(s) => Ok(s.clone()),
        Value::Integer(i) => Ok(i.to_string()),
        Value::Float(f) => Ok(crate::parse::num(*f)),
        _ => Err("an array may hold only numbers or strings".to_owned()),
    };
    match v {
        Value::Boolean(true) => Ok(Some(String::new())),
        Value::Boolean(false) => Ok(None),
        Value::Array(items) => Ok(Some(
            items
                .iter()
                .map(scalar)
                .collect::<Result<Vec<_>, _>>()?
                .join(","),
        )),
        Value::Table(_) => Err("must be a value, not a table".to_owned()),
        Value::Datetime(_) => Err("must be a number, a string or true/false".to_owned()),
        other => scalar(other).map(Some),
    }
}

/// The words `--key=value` (or `--key` for a switch) that `file` gives for `cmd`'s flags,
/// skipping the keys in `skip`. Keys of another jservo process are left out; unknown keys and
/// values the flag refuses are errors naming the key and the file.
fn file_flags(
    cmd: &Command,
    text: &str,
    file: &Path,
    skip: &[String],
) -> Result<Vec<String>, clap::Error> {
    let table: toml::Table = text
        .parse()
        .map_err(|e| error(format!("config file {}: {e}", file.display())))?;
    let own = keys(cmd);
    let all = all_keys();
    let mut words = Vec::new();
    for (key, value) in &table {
        if !own.contains(key) {
            if all.contains(key) {
                continue; // the other process's
            }
            return Err(error(format!(
                "unknown key `{key}` in the config file {} (the keys are the flags' names, \
                 see `jservo config --default`)",
                file.display()
            )));
        }
        if skip.contains(key) {
            continue;
        }
        let arg = cmd
            .get_arguments()
            .find(|a| a.get_long() == Some(key.as_str()))
            .expect("an own key is an argument");
        let switch = matches!(arg.get_action(), ArgAction::SetTrue);
        let bad = |why: String| {
            error(format!(
                "config file {}: key `{key}`: {why}",
                file.display()
            ))
        };
        let word = match (flag_value(value).map_err(bad)?, switch) {
            (None, true) => continue,
            (Some(v), true) if v.is_empty() => format!("--{key}"),
            (_, true) => return Err(bad("must be true or false".to_owned())),
            // A flag with a value may still take true/false (`feedforward = false`): its
            // parser decides below.
            (None, false) | (Some(_), false) if value.is_bool() => {
                format!("--{key}={}", value.as_bool().unwrap_or_default())
            }
            (Some(v), false) => format!("--{key}={v}"),
            (None, false) => unreachable!("only booleans give no value"),
        };
        // Each value alone through its flag's own parser, so that the error names the key
        // (not through the whole command: a flag that requires another, `robot-model` and
        // `tip-link`, is checked with its partner when all the words are parsed together).
        let alone = Command::new("config")
            .arg(
                arg.clone()
                    .requires(clap::builder::Resettable::Reset)
                    .conflicts_with(clap::builder::Resettable::Reset),
            )
            .no_binary_name(true);
        if let Err(e) = alone.try_get_matches_from([OsString::from(&word)]) {
            let why = e.to_string();
            let why = why
                .lines()
                .next()
                .unwrap_or("")
                .trim_start_matches("error: ");
            if value.is_bool() {
                return Err(bad(format!("must be a value, not true/false ({why})")));
            }
            return Err(bad(why.to_owned()));
        }
        words.push(word);
    }
    Ok(words)
}

/// Parses `A` from `tail` (the words after the program or subcommand name) with the flags of
/// the config `file` merged in, the command line winning (a file key is also dropped when a
/// flag given on the command line conflicts with it, e.g. `--track` over the file's `goto`).
/// The file is a regular file of at most [`jservo_wire::files::CONFIG_MAX_BYTES`].
pub fn parse_with_file<A: Args + FromArgMatches>(
    name: &'static str,
    tail: &[OsString],
    file: &Path,
) -> Result<A, clap::Error> {
    let text = jservo_wire::files::read_text_bounded(
        file,
        jservo_wire::files::CONFIG_MAX_BYTES,
        "a config file",
    )
    .map_err(|e| error(e.to_string()))?;
    parse_with_text(name, tail, &text, file)
}

/// [`parse_with_file`] with the file's `text` already read (`file` names it in errors).
pub fn parse_with_text<A: Args + FromArgMatches>(
    name: &'static str,
    tail: &[OsString],
    text: &str,
    file: &Path,
) -> Result<A, clap::Error> {
    let cmd = command_of::<A>(name);
    let argv = |words: &[OsString]| {
        std::iter::once(OsString::from(name))
            .chain(words.iter().cloned())
            .collect::<Vec<_>>()
    };
    // Which flags the command line gives (what they require may be in the file: checked
    // when everything is parsed together below).
    let given = cmd
        .clone()
        .mut_args(|a| a.requires(clap::builder::Resettable::Reset))
        .try_get_matches_from(argv(tail))?;
    // A flag on the command line drops the file keys it conflicts with (either way round).
    let on_cli: Vec<&clap::Arg> = cmd
        .get_arguments()
        .filter(|a| {
            given.value_source(a.get_id().as_str()) == Some(clap::parser::ValueSource::CommandLine)
        })
        .collect();
    let skip: Vec<String> = cmd
        .get_arguments()
        .filter(|a| {
            on_cli.iter().any(|c| {
                cmd.get_arg_conflicts_with(c)
                    .iter()
                    .any(|x| x.get_id() == a.get_id())
                    || cmd
                        .get_arg_conflicts_with(a)
                        .iter()
                        .any(|x| x.get_id() == c.get_id())
            })
        })
        .filter_map(|a| a.get_long().map(str::to_owned))
        .collect();
    let mut words: Vec<OsString> = file_flags(&cmd, text, file, &skip)?
        .into_iter()
        .map(OsString::from)
        .collect();
    words.extend(tail.iter().cloned());
    let m = cmd
        .args_override_self(true)
        .try_get_matches_from(argv(&words))?;
    A::from_arg_matches(&m)
}

fn toml_value(text: &str) -> String {
    if text == "true" || text == "false" || text.parse::<f64>().is_ok_and(f64::is_finite) {
        text.to_owned()
    } else {
        format!("{:?}", text)
    }
}

/// The keys of `cmd` that `include` takes, each commented out at its default, under `title`;
/// a key an earlier section shows is not repeated (a TOML file has each key once).
fn section(out: &mut String, title: &str, cmd: &Command, include: &dyn Fn(&str) -> bool) {
    out.push_str(&format!("\n# --- {title}\n"));
    for arg in cmd.get_arguments() {
        let Some(key) = arg.get_long() else { continue };
        if key == "help" || key == "version" || !include(key) {
            continue;
        }
        if out.contains(&format!("\n#{key} = ")) {
            continue;
        }
        let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
        out.push('\n');
        for line in textwrap(&help, 92) {
            out.push_str(&format!("# {line}\n"));
        }
        let values: Vec<String> = arg
            .get_possible_values()
            .iter()
            .filter(|v| !v.is_hide_set())
            .map(|v| v.get_name().to_owned())
            .collect();
        let is_switch = matches!(arg.get_action(), ArgAction::SetTrue);
        if !values.is_empty() && !is_switch {
            out.push_str(&format!("# One of: {}.\n", values.join(", ")));
        }
        match arg.get_default_values().first() {
            _ if is_switch => out.push_str(&format!("#{key} = false\n")),
            Some(d) => {
                out.push_str(&format!("#{key} = {}\n", toml_value(&d.to_string_lossy())));
            }
            None => {
                let placeholder = arg
                    .get_value_names()
                    .and_then(|n| n.first().map(|s| s.to_string()))
                    .unwrap_or_else(|| "VALUE".to_owned());
                out.push_str(&format!("# (no default)\n#{key} = {placeholder:?}\n"));
            }
        }
    }
}

fn textwrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        if !line.is_empty() && line.len() + 1 + word.len() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// A config file with every key, each commented out at its default (`jservo config
/// --default`): remove the `#` in front of a key to set it.
pub fn template() -> String {
    let mut out = String::from(
        "# jservo configuration: give it to `jservod --config FILE`, `jservo-plant \
         sim|franka|ros2 --config FILE`,\n# `jservo up --config FILE` or `jservo ros2 --config \
         FILE`. The keys are the flags' names; a flag on the \
         command line\n# wins over the file. Each process takes its own keys and leaves the \
         other's. Every key is\n# shown commented out at its default: remove the `#` in front \
         of a key to set it.\n",
    );
    let control = keys(&command_of::<ControlArgs>("control"));
    let all = |_: &str| true;
    section(
        &mut out,
        "both processes",
        &command_of::<SharedArgs>("shared"),
        &|k| k != "config",
    );
    section(
        &mut out,
        "jservod: estimator and controller (the same flags as `jservo sim`)",
        &command_of::<ControlArgs>("control"),
        &all,
    );
    section(
        &mut out,
        "jservod: the control loop",
        &command_of::<DaemonArgs>("daemon"),
        &|k| !control.iter().any(|c| c == k),
    );
    section(
        &mut out,
        "jservo-plant sim: the simulated robot and its sensor (the same flags as `jservo sim`)",
        &command_of::<PlantArgs>("plant"),
        &all,
    );
    section(
        &mut out,
        "jservo-plant franka: the FR3 (`jservo up --plant franka`)",
        &command_of::<FrankaLinkArgs>("franka"),
        &all,
    );
    section(
        &mut out,
        "jservo-plant sim and franka: the process",
        &command_of::<PlantProcessArgs>("process"),
        &all,
    );
    section(&mut out, "jservo up", &command_of::<UpArgs>("up"), &|k| {
        k == "run-dir" || k == "plant"
    });
    section(
        &mut out,
        "jservo-plant ros2 and jservo ros2: the ROS 2 graph",
        &command_of::<DdsArgs>("dds"),
        &all,
    );
    section(
        &mut out,
        "jservo-plant ros2: a ros2_control robot (keys shown above are not repeated)",
        &command_of::<PlantRos2Args>("ros2"),
        &|k| k != "config",
    );
    section(
        &mut out,
        "jservo ros2: the bridge",
        &command_of::<Ros2BridgeArgs>("bridge"),
        &|k| k != "config",
    );
    out
}

#[cfg(test)]
mod tests;
