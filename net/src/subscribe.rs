//! Subscribing and decoding: a callback on Zenoh's receiving thread for the control messages,
//! a ring that drops the oldest for the rest; payloads decoded as JSON with the schema and values checked.

use cdpr_proto::msg::{Message, MessageError};
use zenoh::Session;
use zenoh::sample::Sample;

use crate::error::{NetError, Result};

/// Decodes a sample's payload as message `M` (JSON, schema, values checked).
pub fn decode<M: Message>(sample: &Sample) -> Result<M, MessageError> {
    M::from_json(&sample.payload().to_bytes())
}

/// A subscriber that runs `callback` on Zenoh's receiving thread for each sample: the fast path
/// of the control messages (no channel, no second thread). The callback must not block.
pub async fn subscribe_with<F>(
    session: &Session,
    key: String,
    callback: F,
) -> Result<zenoh::pubsub::Subscriber<()>>
where
    F: Fn(Sample) + Send + Sync + 'static,
{
    // Every sample in the process's flight log, where one is armed (crate::flight).
    let logged = move |s: Sample| {
        log_received(&s);
        callback(s)
    };
    session
        .declare_subscriber(key.clone())
        .callback(logged)
        .await
        .map_err(NetError::zenoh(format!("cannot subscribe to {key}")))
}

/// Logs a received sample in the process's flight log, if one is armed ([`crate::flight`]):
/// [`subscribe_with`] does it for each sample; a reader of a [`Subscriber`] calls it for each
/// sample it takes.
pub fn log_received(s: &Sample) {
    if crate::flight::armed() {
        crate::flight::received(s.key_expr().as_str(), &s.payload().to_bytes());
    }
}

/// The subscriber [`subscribe`] and [`watch_peers`] return: samples queue in a ring of
/// [`QUEUE`] that drops the oldest when full.
pub type Subscriber = zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<Sample>>;

/// Samples a [`Subscriber`] holds before it drops the oldest. Zenoh's default handler is a
/// bounded FIFO whose sender blocks when it is full, and it sends from Zenoh's own receiving
/// thread: a reader that falls behind (a flood on one key, a queue nobody reads any more) then
/// stalls every key of the process. A ring never blocks that thread.
pub const QUEUE: usize = 4096;

/// A subscriber whose samples queue in a ring of [`QUEUE`] (the oldest dropped when full).
pub async fn subscribe(session: &Session, key: String) -> Result<Subscriber> {
    session
        .declare_subscriber(key.clone())
        .with(zenoh::handlers::RingChannel::new(QUEUE))
        .await
        .map_err(NetError::zenoh(format!("cannot subscribe to {key}")))
}
