//! `jservod --foxglove ADDR:PORT`: the recorder's channels served live over the Foxglove
//! WebSocket protocol (the Foxglove SDK's server, on its own threads). The recorder's thread
//! hands each message to [`FoxgloveSink`]; the control thread is not involved beyond the copy
//! it makes for any recording.

use std::sync::Arc;

use anyhow::{anyhow, Result};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use jservo_record::channels::{json_schema, Topic};
use jservo_record::recorder::Sink;

/// The live channels, one per recording channel.
pub struct FoxgloveSink {
    channels: Vec<Arc<RawChannel>>,
}

impl Sink for FoxgloveSink {
    fn message(&mut self, topic: Topic, log_time: u64, json: &str) {
        // Nobody subscribed: RawChannel skips the work.
        self.channels[topic as usize].log_with_meta(
            json.as_bytes(),
            PartialMetadata {
                log_time: Some(log_time),
            },
        );
    }
}

/// A running server.
pub struct Server {
    handle: foxglove::WebSocketServerHandle,
    /// The channels live as long as their context.
    _context: Arc<Context>,
}

impl Server {
    /// The port it listens on (the one asked for, or the one the OS chose for port 0).
    pub fn port(&self) -> u16 {
        self.handle.port()
    }

    /// Stops it.
    pub fn stop(self) {
        let _ = self.handle.stop();
    }
}

/// Starts a server on `addr` (`HOST:PORT`) and the sink that feeds it.
pub fn start(addr: &str, robot: &str) -> Result<(Server, FoxgloveSink)> {
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| anyhow!("--foxglove wants HOST:PORT, got `{addr}`"))?;
    let port: u16 = port
        .parse()
        .map_err(|_| anyhow!("--foxglove: `{port}` is not a port number"))?;
    let ctx = Context::new();
    let mut channels = Vec::new();
    for t in Topic::ALL {
        let c = t.channel();
        let ch = ChannelBuilder::new(c.topic)
            .message_encoding("json")
            .schema(Schema::new(
                c.schema,
                "jsonschema",
                json_schema(c).into_bytes(),
            ))
            .context(&ctx)
            .build_raw()
            .map_err(|e| anyhow!("foxglove channel {}: {e}", c.topic))?;
        channels.push(ch);
    }
    let handle = WebSocketServer::new()
        .name(format!("jservod {robot}"))
        .bind(host.trim_start_matches('[').trim_end_matches(']'), port)
        .context(&ctx)
        .start_blocking()
        .map_err(|e| anyhow!("--foxglove {addr}: {e}"))?;
    Ok((
        Server {
            handle,
            _context: ctx,
        },
        FoxgloveSink { channels },
    ))
}
