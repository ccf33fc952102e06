//! The MCAP file: written chunked and zstd-compressed with a summary and indexes (so Foxglove
//! seeks in it), read back as a stream of (topic, time, JSON).

use std::collections::{BTreeMap, HashMap};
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
    move |e| {
        // The OS's own words ("No space left on device"), not only the crate's.
        let cause = std::error::Error::source(&e).map_or(String::new(), |c| format!(": {c}"));
        FileError(format!("{what}: {e}{cause}"))
    }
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

/// The most one chunk may hold decompressed (jservo writes chunks of 1 MiB).
pub const MAX_CHUNK_BYTES: u64 = 64 << 20;
/// The most a chunk may grow when decompressed (jservo's JSON compresses about tenfold): a
/// file of a few kilobytes that would unpack to gigabytes is refused before it is unpacked.
pub const MAX_RATIO: u64 = 1000;
/// The most chunks a recording may have.
pub const MAX_CHUNKS: u64 = 1 << 20;

fn read_error(e: impl std::fmt::Display) -> FileError {
    FileError(format!("cannot read the recording: {e}"))
}

// The record kinds read (the MCAP specification's opcodes).
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_METADATA: u8 = 0x0C;
const OP_DATA_END: u8 = 0x0F;
const OP_FOOTER: u8 = 0x02;

/// A cursor over a record's body: every read is checked against what is there (a length
/// field is never trusted to size an allocation).
struct Cursor<'a> {
    b: &'a [u8],
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let (head, rest) = (self.b.get(..n)?, self.b.get(n..)?);
        self.b = rest;
        Some(head)
    }
    fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|b| u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    fn string(&mut self) -> Option<&'a str> {
        let n = self.u32()? as usize;
        std::str::from_utf8(self.take(n)?).ok()
    }
    fn rest(self) -> &'a [u8] {
        self.b
    }
}

/// The records of `buf` (opcode, body) in order, each checked to be whole; the error says
/// where a record was cut short or too long.
fn records(buf: &[u8]) -> impl Iterator<Item = Result<(u8, &[u8]), FileError>> {
    let mut c = Cursor { b: buf };
    std::iter::from_fn(move || {
        if c.b.is_empty() {
            return None;
        }
        let (Some(op), Some(len)) = (c.take(1).map(|b| b[0]), c.u64()) else {
            c.b = &[];
            return Some(Err(read_error("a record cut short")));
        };
        match usize::try_from(len).ok().and_then(|n| c.take(n)) {
            Some(body) => Some(Ok((op, body))),
            None => {
                c.b = &[];
                Some(Err(read_error(format!(
                    "a record says it is {len} bytes long, more than is left"
                ))))
            }
        }
    })
}

/// A chunk's records, decompressed within the limits.
fn unpack(body: &[u8]) -> Result<std::borrow::Cow<'_, [u8]>, FileError> {
    let bad = || read_error("a chunk whose header is cut short");
    let mut c = Cursor { b: body };
    let (_start, _end) = (c.u64().ok_or_else(bad)?, c.u64().ok_or_else(bad)?);
    let size = c.u64().ok_or_else(bad)?;
    let _crc = c.u32().ok_or_else(bad)?;
    let compression = c.string().ok_or_else(bad)?;
    let packed = c.u64().ok_or_else(bad)?;
    let data = c.rest();
    if packed > data.len() as u64 {
        return Err(read_error("a chunk says it holds more bytes than it does"));
    }
    let data = &data[..packed as usize];
    if size > MAX_CHUNK_BYTES {
        return Err(read_error(format!(
            "a chunk says it holds {} decompressed, more than a chunk may ({})",
            jservo_wire::files::bytes(size),
            jservo_wire::files::bytes(MAX_CHUNK_BYTES)
        )));
    }
    if size > MAX_RATIO * packed + 4096 {
        return Err(read_error(format!(
            "a chunk of {} says it holds {} decompressed: more than {MAX_RATIO} times its size, \
             which no recording compresses to",
            jservo_wire::files::bytes(packed),
            jservo_wire::files::bytes(size)
        )));
    }
    match compression {
        "" if packed == size => Ok(std::borrow::Cow::Borrowed(data)),
        "" => Err(read_error(
            "an uncompressed chunk whose size is not its own",
        )),
        "zstd" => {
            let out = zstd::bulk::decompress(data, size as usize)
                .map_err(|e| read_error(format!("a chunk does not decompress: {e}")))?;
            if out.len() as u64 != size {
                return Err(read_error(
                    "a chunk decompresses to another size than it says",
                ));
            }
            Ok(std::borrow::Cow::Owned(out))
        }
        other => Err(read_error(format!(
            "a chunk is compressed with `{other}`; jservo reads zstd and uncompressed chunks"
        ))),
    }
}

/// A `Metadata` record's name and map.
fn metadata(body: &[u8]) -> Option<(&str, BTreeMap<String, String>)> {
    let mut c = Cursor { b: body };
    let name = c.string()?;
    let len = c.u32()? as usize;
    let mut m = Cursor { b: c.take(len)? };
    let mut map = BTreeMap::new();
    while !m.b.is_empty() {
        let (k, v) = (m.string()?, m.string()?);
        map.insert(k.to_owned(), v.to_owned());
    }
    Some((name, map))
}

impl Recording {
    /// Reads `path` (a regular file of at most [`jservo_wire::files::RECORDING_MAX_BYTES`]).
    pub fn open(path: &Path) -> Result<Recording, FileError> {
        let bytes = jservo_wire::files::read_bounded(
            path,
            jservo_wire::files::RECORDING_MAX_BYTES,
            "a recording",
        )
        .map_err(|e| FileError(e.to_string()))?;
        Recording::from_bytes(bytes).map_err(|e| FileError(format!("{}{}", path.display(), e.0)))
    }

    /// A recording from its bytes (the error, without a file name, starts with ` `).
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Recording, FileError> {
        if !bytes.starts_with(MAGIC) {
            return Err(FileError(
                " is not an MCAP file (a recording of `jservod --record`, `jservo record` or \
                 `jservo sim --record`)"
                    .into(),
            ));
        }
        Ok(Recording { bytes })
    }

    /// Whether the file ends with MCAP's footer (a recording still being written, or cut
    /// short by a crash, does not).
    pub fn is_complete(&self) -> bool {
        is_complete(&self.bytes)
    }

    /// The data section's records (after the magic, up to the data end), each whole.
    fn data_records(&self) -> impl Iterator<Item = Result<(u8, &[u8]), FileError>> {
        records(&self.bytes[MAGIC.len()..])
            .take_while(|r| !matches!(r, Ok((OP_DATA_END | OP_FOOTER, _))))
    }

    /// The summary the writer left (None: the file was not finished).
    pub fn summary(&self) -> Option<BTreeMap<String, String>> {
        if !self.is_complete() {
            return None;
        }
        self.data_records()
            .map_while(Result::ok)
            .filter(|(op, _)| *op == OP_METADATA)
            .filter_map(|(_, body)| metadata(body))
            .find(|(name, _)| *name == SUMMARY_METADATA)
            .map(|(_, map)| map)
    }

    /// Calls `f(topic, log_time, message)` for each jservo message in file order (messages
    /// of other channels are skipped); stops at `f`'s first error. A file cut short (the
    /// writer was killed) is read up to its last whole chunk. jservo's own reader of the MCAP
    /// records, bounded whatever the file says: no length field sizes an allocation, at most
    /// [`MAX_CHUNKS`] chunks of at most [`MAX_CHUNK_BYTES`] each, none decompressing to more
    /// than [`MAX_RATIO`] times its size.
    pub fn for_each<E: From<FileError>>(
        &self,
        mut f: impl FnMut(Topic, u64, &Value) -> Result<(), E>,
    ) -> Result<(), E> {
        let complete = self.is_complete();
        let mut topics: HashMap<u16, Option<Topic>> = HashMap::new();
        let mut handle = |op: u8, body: &[u8]| -> Result<(), E> {
            let bad = |what: &str| read_error(format!("a {what} record cut short"));
            let mut c = Cursor { b: body };
            match op {
                OP_CHANNEL => {
                    let id = c.u16().ok_or_else(|| bad("channel"))?;
                    let _schema = c.u16().ok_or_else(|| bad("channel"))?;
                    let topic = c.string().ok_or_else(|| bad("channel"))?;
                    topics.insert(id, Topic::of(topic));
                }
                OP_MESSAGE => {
                    let channel = c.u16().ok_or_else(|| bad("message"))?;
                    let sequence = c.u32().ok_or_else(|| bad("message"))?;
                    let log_time = c.u64().ok_or_else(|| bad("message"))?;
                    let _publish = c.u64().ok_or_else(|| bad("message"))?;
                    let Some(Some(topic)) = topics.get(&channel).copied() else {
                        return Ok(());
                    };
                    let v: Value = serde_json::from_slice(c.rest()).map_err(|e| {
                        FileError(format!(
                            "a {} message (sequence {sequence}) is not JSON: {e}",
                            topic.channel().topic
                        ))
                    })?;
                    f(topic, log_time, &v)?;
                }
                _ => {}
            }
            Ok(())
        };
        let mut chunks = 0u64;
        for rec in self.data_records() {
            let (op, body) = match rec {
                Ok(r) => r,
                // A file cut short ends with a record cut short.
                Err(_) if !complete => break,
                Err(e) => return Err(e.into()),
            };
            if op != OP_CHUNK {
                handle(op, body)?;
                continue;
            }
            chunks += 1;
            if chunks > MAX_CHUNKS {
                return Err(read_error(format!("more than {MAX_CHUNKS} chunks")).into());
            }
            // A chunk that is here whole: its errors are the file's, cut short or not.
            let inner = unpack(body)?;
            for r in records(&inner) {
                let (op, body) = r?;
                handle(op, body)?;
            }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// An MCAP file of one chunk record that claims `size` bytes decompressed and holds
    /// `data`, with the closing magic.
    fn one_chunk(size: u64, compression: &str, data: &[u8]) -> Vec<u8> {
        let mut body = Vec::new();
        body.extend_from_slice(&0u64.to_le_bytes()); // start time
        body.extend_from_slice(&0u64.to_le_bytes()); // end time
        body.extend_from_slice(&size.to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes()); // crc
        body.extend_from_slice(&(compression.len() as u32).to_le_bytes());
        body.extend_from_slice(compression.as_bytes());
        body.extend_from_slice(&(data.len() as u64).to_le_bytes());
        body.extend_from_slice(data);
        let mut f = MAGIC.to_vec();
        // A header record: profile and library, both empty.
        f.push(0x01);
        f.extend_from_slice(&8u64.to_le_bytes());
        f.extend_from_slice(&[0; 8]);
        f.push(0x06);
        f.extend_from_slice(&(body.len() as u64).to_le_bytes());
        f.extend_from_slice(&body);
        f.extend_from_slice(MAGIC);
        f
    }

    fn read_all(bytes: Vec<u8>) -> Result<usize, FileError> {
        let rec = Recording::from_bytes(bytes)?;
        let mut n = 0;
        rec.for_each(|_, _, _| -> Result<(), FileError> {
            n += 1;
            Ok(())
        })?;
        Ok(n)
    }

    /// A zstd chunk that claims 2 GiB (it took 4.2 GB to read before), one that claims far
    /// more than its data could hold, one that lies about its size and an unknown compression
    /// are refused before anything large is allocated.
    #[test]
    fn chunks_that_would_unpack_to_gigabytes_are_refused() {
        let zeros = zstd::bulk::compress(&vec![0u8; 1 << 20], 19).unwrap();
        for (size, compression, data, says) in [
            (
                2u64 << 30,
                "zstd",
                &zeros[..],
                "more than a chunk may (64 MiB)",
            ),
            (
                60 << 20,
                "zstd",
                &zeros[..],
                "more than 1000 times its size",
            ),
            (50_000, "zstd", &zeros[..], "does not decompress"),
            (10, "lz4", &[0u8; 10][..], "compressed with `lz4`"),
        ] {
            let e = read_all(one_chunk(size, compression, data)).unwrap_err().0;
            assert!(e.contains(says), "{size} {compression}: {e}");
        }
        let e = Recording::from_bytes(b"not mcap".to_vec()).err().unwrap().0;
        assert!(e.contains("is not an MCAP file"), "{e}");
    }
}
