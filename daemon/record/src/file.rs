//! The MCAP file: written chunked and zstd-compressed with a summary and indexes (so Foxglove
//! seeks in it), read back as a stream of (topic, time, JSON).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use serde_json::Value;

use crate::channels::{json_schema, Topic};

/// The metadata record a finished recording carries: what was written and what was lost.
pub const SUMMARY_METADATA: &str = "jservo.summary";

/// Creates a new recording file: never overwrites one, never follows a symbolic link.
pub fn create(path: &Path) -> Result<File, FileError> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| {
            FileError(if e.kind() == std::io::ErrorKind::AlreadyExists {
                format!(
                    "{} exists: choose a new file name (a recording never overwrites a file)",
                    path.display()
                )
            } else {
                format!("cannot create {}: {e}", path.display())
            })
        })
}

/// An MCAP or file error, with what was being done.
#[derive(Debug)]
pub struct FileError(pub String);

impl std::fmt::Display for FileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for FileError {}

fn err(what: &str) -> impl Fn(mcap::McapError) -> FileError + '_ {
    move |e| FileError(format!("{what}: {e}"))
}

/// A recording being written.
pub struct Writer {
    mcap: mcap::Writer<BufWriter<File>>,
    ids: [u16; Topic::ALL.len()],
    seq: u32,
    /// JSON bytes written so far (before compression).
    pub json_bytes: u64,
}

impl Writer {
    /// Starts a recording in `file` (created by the caller, with the permissions it chose),
    /// its first message the configuration `config` (a JSON object) at `log_time`.
    pub fn create(file: File, config: &str, log_time: u64) -> Result<Writer, FileError> {
        let opts = mcap::WriteOptions::new()
            .profile("")
            .library(format!("jservo {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20));
        let mut mcap = opts
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(err("cannot start the MCAP file"))?;
        let mut ids = [0u16; Topic::ALL.len()];
        for t in Topic::ALL {
            let c = t.channel();
            let schema = mcap
                .add_schema(c.schema, "jsonschema", json_schema(c).as_bytes())
                .map_err(err("cannot write a schema"))?;
            ids[t as usize] = mcap
                .add_channel(schema, c.topic, "json", &BTreeMap::new())
                .map_err(err("cannot write a channel"))?;
        }
        let mut w = Writer {
            mcap,
            ids,
            seq: 0,
            json_bytes: 0,
        };
        w.write(Topic::Config, log_time, config)?;
        Ok(w)
    }

    /// Writes one message.
    pub fn write(&mut self, topic: Topic, log_time: u64, json: &str) -> Result<(), FileError> {
        self.seq = self.seq.wrapping_add(1);
        self.json_bytes += json.len() as u64;
        let header = mcap::records::MessageHeader {
            channel_id: self.ids[topic as usize],
            sequence: self.seq,
            log_time,
            publish_time: log_time,
        };
        self.mcap
            .write_to_known_channel(&header, json.as_bytes())
            .map_err(err("cannot write a message"))
    }

    /// Ends the file with the summary metadata `summary`, the index and the footer.
    pub fn finish(mut self, summary: BTreeMap<String, String>) -> Result<(), FileError> {
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: SUMMARY_METADATA.to_owned(),
                metadata: summary,
            })
            .map_err(err("cannot write the summary"))?;
        self.mcap.finish().map_err(err("cannot finish the file"))?;
        Ok(())
    }
}

/// A recording read into memory.
pub struct Recording {
    bytes: Vec<u8>,
}

/// MCAP's magic, at both ends of a complete file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

impl Recording {
    /// Reads `path`.
    pub fn open(path: &Path) -> Result<Recording, FileError> {
        let bytes = std::fs::read(path)
            .map_err(|e| FileError(format!("cannot read {}: {e}", path.display())))?;
        if !bytes.starts_with(MAGIC) {
            return Err(FileError(format!(
                "{} is not an MCAP file (a recording of `jservod --record`, `jservo record` \
                 or `jservo sim --record`)",
                path.display()
            )));
        }
        Ok(Recording { bytes })
    }

    /// Whether the file ends with MCAP's footer (a recording still being written, or cut
    /// short by a crash, does not).
    pub fn is_complete(&self) -> bool {
        is_complete(&self.bytes)
    }

    /// The summary the writer left (None: the file was not finished).
    pub fn summary(&self) -> Option<BTreeMap<String, String>> {
        let summary = mcap::Summary::read(&self.bytes).ok()??;
        let idx = summary
            .metadata_indexes
            .iter()
            .find(|m| m.name == SUMMARY_METADATA)?;
        mcap::read::metadata(&self.bytes, idx)
            .ok()
            .map(|m| m.metadata)
    }

    /// Calls `f(topic, log_time, message)` for each jservo message in file order (messages
    /// of other channels are skipped); stops at `f`'s first error. A file cut short (the
    /// writer was killed) is read up to its last whole chunk.
    pub fn for_each<E: From<FileError>>(
        &self,
        mut f: impl FnMut(Topic, u64, &Value) -> Result<(), E>,
    ) -> Result<(), E> {
        let stream = mcap::MessageStream::new(&self.bytes)
            .map_err(|e| FileError(format!("cannot read the recording: {e}")))?;
        let complete = self.is_complete();
        for m in stream {
            let m = match m {
                Ok(m) => m,
                Err(_) if !complete => break,
                Err(e) => return Err(FileError(format!("cannot read the recording: {e}")).into()),
            };
            let Some(topic) = Topic::of(&m.channel.topic) else {
                continue;
            };
            let v: Value = serde_json::from_slice(&m.data).map_err(|e| {
                FileError(format!(
                    "a {} message (sequence {}) is not JSON: {e}",
                    m.channel.topic, m.sequence
                ))
            })?;
            f(topic, m.log_time, &v)?;
        }
        Ok(())
    }

    /// The configuration message.
    pub fn config(&self) -> Result<Value, FileError> {
        let mut config = None;
        let r: Result<(), FileError> = self.for_each(|t, _, v| {
            if t == Topic::Config && config.is_none() {
                config = Some(v.clone());
            }
            Ok(())
        });
        r?;
        config.ok_or_else(|| FileError("the recording has no /jservo/config message".into()))
    }
}

/// Whether the file at `path` ends with MCAP's closing magic (reads only its tail).
pub fn is_complete_file(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = File::open(path) else {
        return false;
    };
    let mut tail = [0u8; MAGIC.len()];
    f.seek(SeekFrom::End(-(MAGIC.len() as i64)))
        .and_then(|_| f.read_exact(&mut tail))
        .is_ok()
        && tail == MAGIC
}

/// Whether `bytes` end with MCAP's closing magic.
pub fn is_complete(bytes: &[u8]) -> bool {
    bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC)
}
