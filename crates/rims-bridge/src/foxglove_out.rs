//! The Foxglove WebSocket protocol side: one channel per recorded topic, created when its
//! first message arrives, with the recording's schema (`ros2msg`) and the recorded CDR bytes
//! as they are — a layout made on a file works live.

use anyhow::Context as _;
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

/// The running server and its channels.
#[derive(Clone)]
pub struct Foxglove {
    addr: SocketAddr,
    channels: Arc<Mutex<HashMap<String, Option<Arc<RawChannel>>>>>,
    _server: Arc<foxglove::WebSocketServerHandle>,
}

/// The `ros2msg` text of a schema the daemon records.
pub fn schema_text(name: &str) -> Option<&'static str> {
    rims_record::schema::schema_text(name).or(match name {
        rims_daemon::status::STATUS_SCHEMA_NAME => Some(rims_daemon::status::STATUS_SCHEMA_TEXT),
        rims_record::run::NOTE_SCHEMA_NAME => Some(rims_record::run::NOTE_SCHEMA),
        _ => None,
    })
}

impl Foxglove {
    /// Listen on `listen` (`host:port`).
    pub async fn start(listen: &str) -> anyhow::Result<Foxglove> {
        let addr: SocketAddr = listen.parse().context("not an address")?;
        let handle = WebSocketServer::new()
            .name(concat!("rims-bridge ", env!("CARGO_PKG_VERSION")))
            .bind(addr.ip().to_string(), addr.port())
            .start()
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen: {e}"))?;
        let addr = SocketAddr::new(addr.ip(), handle.port());
        Ok(Foxglove {
            addr,
            channels: Arc::default(),
            _server: Arc::new(handle),
        })
    }

    /// The address served.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Publish one recorded message.
    pub fn log(&self, topic: &str, schema_name: &str, log_time_ns: u64, cdr: &[u8]) {
        let channel = {
            let mut map = self.channels.lock().unwrap_or_else(|e| e.into_inner());
            map.entry(topic.to_string())
                .or_insert_with(|| {
                    let Some(text) = schema_text(schema_name) else {
                        tracing::warn!("{topic}: unknown schema {schema_name}; not served");
                        return None;
                    };
                    ChannelBuilder::new(topic)
                        .message_encoding("cdr")
                        .schema(Schema::new(schema_name, "ros2msg", text.as_bytes()))
                        .build_raw()
                        .map_err(|e| tracing::warn!("{topic}: cannot create the channel: {e}"))
                        .ok()
                })
                .clone()
        };
        if let Some(c) = channel {
            c.log_with_meta(
                cdr,
                PartialMetadata {
                    log_time: Some(log_time_ns),
                },
            );
        }
    }
}
