//! The live view: the recording's channels served over the Foxglove WebSocket protocol
//! (<https://github.com/foxglove/ws-protocol>, subprotocol `foxglove.sdk.v1`), so that the
//! Foxglove app, or any client of that protocol, connected to `ws://HOST:PORT` sees the robot
//! move while it moves. Built on the Foxglove SDK's server: each channel is advertised when its
//! first message comes, and a message goes only to the clients subscribed to its channel.
//!
//! A client that subscribes the moment it reads an advertisement may be answered with a status
//! "Unknown channel ID": the SDK's server (0.30.3) sends the advertisement before it records the
//! channel as advertised to that client. Subscribing again succeeds (the Foxglove app subscribes
//! later, when a panel asks; `record/tests/round_trip.rs` shows a client that asks again).

use std::collections::HashMap;
use std::sync::Arc;

use foxglove::{
    Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};

use crate::error::RecordError;
use crate::topics::ChannelSpec;

/// Default port of the live view (Foxglove's own default).
pub const DEFAULT_PORT: u16 = 8765;

/// A running live-view server.
pub struct LiveView {
    context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    channels: HashMap<String, Arc<RawChannel>>,
    port: u16,
}

impl LiveView {
    /// Starts a server on `host:port` (port 0: a free one, see [`LiveView::port`]).
    pub fn start(host: &str, port: u16) -> Result<Self, RecordError> {
        let context = Context::new();
        let server = WebSocketServer::new()
            .name("cdpr")
            .bind(host, port)
            .context(&context)
            .start_blocking()
            .map_err(|e| RecordError::Live {
                port,
                reason: e.to_string(),
            })?;
        let port = server.port();
        Ok(Self {
            context,
            server: Some(server),
            channels: HashMap::new(),
            port,
        })
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Sends one message on `topic` to the clients subscribed to it, advertising the channel
    /// first if it is new.
    pub fn log(&mut self, spec: &ChannelSpec, data: &[u8], log_ns: u64) -> Result<(), RecordError> {
        let topic = spec.topic;
        let channel = match self.channels.get(topic) {
            Some(c) => c.clone(),
            None => {
                let c = self
                    .context
                    .channel_builder(topic)
                    .message_encoding(spec.encoding)
                    .schema(Schema::new(
                        spec.schema_name,
                        spec.schema_encoding,
                        spec.schema.to_vec(),
                    ))
                    .build_raw()
                    .map_err(|e| RecordError::Live {
                        port: self.port,
                        reason: format!("channel {topic}: {e}"),
                    })?;
                self.channels.insert(topic.to_string(), c.clone());
                c
            }
        };
        channel.log_with_meta(data, PartialMetadata::with_log_time(log_ns));
        Ok(())
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            // Dropping may happen on an async thread, where waiting would block it.
            s.stop().detach_all();
        }
    }
}
