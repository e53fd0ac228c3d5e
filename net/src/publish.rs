//! Publishing: JSON payloads with a declared encoding, at real-time priority, dropped rather
//! than queued under congestion.

use cdpr_proto::msg::Message;
use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

use crate::error::{NetError, Result};

/// A publisher of one message type on one key: JSON with `application/json` encoding,
/// real-time priority, express, dropping rather than blocking under congestion (a late control
/// message is worthless).
pub async fn publisher(session: &Session, key: String) -> Result<Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .await
        .map_err(NetError::zenoh(format!(
            "cannot declare a publisher on {key}"
        )))
}

/// Publishes one message from async code (the same as [`put_now`]: a put does not wait).
pub async fn put<M: Message>(p: &Publisher<'_>, msg: &M) -> Result<()> {
    put_now(p, msg)
}

/// Publishes one message from synchronous code (a subscriber's callback). A put never blocks
/// here: the publishers drop rather than wait under congestion.
pub fn put_now<M: Message>(p: &Publisher<'_>, msg: &M) -> Result<()> {
    use zenoh::Wait;
    // A chaos run's message loss (crate::fault): the message is lost as on the wire.
    if crate::fault::drops(p.key_expr().as_str()) {
        return Ok(());
    }
    p.put(msg.to_json())
        .wait()
        .map_err(NetError::zenoh(format!("put on {}", p.key_expr())))
}
