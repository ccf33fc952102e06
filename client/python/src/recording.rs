//! `jservo.read` and `jservo.replay`: recordings through `jservo_record`'s own reader and the
//! CLI's replay (`jservo_client::command::recording::replayed`).

use clap::Parser;
use jservo_client::cli::ReplayArgs;
use jservo_client::command::recording::replayed;
use jservo_record::file::Recording;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// One channel's messages: the topic, each message's log time (ns) and its JSON text.
type Channel = (String, Vec<u64>, Vec<String>);

/// The messages of the recording at `path`, channel by channel in file order, and whether the
/// file was complete (a file cut short is read to its last whole chunk).
#[pyfunction]
pub fn read_channels(py: Python<'_>, path: std::path::PathBuf) -> PyResult<(Vec<Channel>, bool)> {
    py.detach(|| {
        let rec = Recording::open(&path)
            .map_err(|e| PyValueError::new_err(format!("{}: {}", path.display(), e.0)))?;
        let mut channels: Vec<Channel> = Vec::new();
        let r: Result<(), jservo_record::file::FileError> = rec.for_each(|topic, time, v| {
            let name = topic.channel().topic;
            let i = match channels.iter().position(|c| c.0 == name) {
                Some(i) => i,
                None => {
                    channels.push((name.to_owned(), Vec::new(), Vec::new()));
                    channels.len() - 1
                }
            };
            channels[i].1.push(time);
            channels[i].2.push(v.to_string());
            Ok(())
        });
        r.map_err(|e| PyValueError::new_err(format!("{}: {}", path.display(), e.0)))?;
        Ok((channels, rec.is_complete()))
    })
}

/// `jservo replay`'s arguments on their own.
#[derive(Parser)]
#[command(name = "replay", no_binary_name = true)]
struct Replay {
    #[command(flatten)]
    args: ReplayArgs,
}

/// `jservo replay` of `flags` (the file, then `--name=value` words): its report as
/// `--json` prints it (text). A replay that disagrees with the recording, with the recorded
/// estimator and settings, is a `JservoError`, as the CLI's exit 1.
#[pyfunction]
pub fn replay(py: Python<'_>, flags: Vec<String>) -> PyResult<String> {
    let parsed = Replay::try_parse_from(&flags).map_err(crate::clap_error)?;
    let done = py
        .detach(|| replayed(&parsed.args))
        .map_err(crate::anyhow_error)?;
    if done.disagrees(&parsed.args) {
        return Err(crate::JservoError::new_err(format!(
            "with the recorded estimator and settings the replayed Ĵ differs from the recorded \
             one from step {} on: the recording and this jservo disagree",
            done.report.first_mismatch_step.unwrap_or_default()
        )));
    }
    Ok(done.json(&parsed.args).to_string())
}
