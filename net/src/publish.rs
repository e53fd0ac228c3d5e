//! Publishing: JSON payloads with a declared encoding, at real-time priority; under congestion
//! dropped in real time, waited for in lockstep ([`Delivery`]).

use cdpr_proto::msg::Message;
use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

use crate::clock::Clock;
use crate::error::{NetError, Result};

/// What a publisher does with a message its link cannot take at once (Zenoh's transmission
/// queue of the real-time priority holds one batch, and waits 1 ms by default before it drops).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Drop it (`CongestionControl::Drop`): in real time a late control message is worthless,
    /// the next period's replaces it, and a put must never hold the loop.
    Latest,
    /// Wait until the link takes it (`CongestionControl::Block`): in lockstep every state and
    /// command must arrive. A dropped one stalled a run until the lockstep timeout, and the run
    /// then diverged from its in-process twin (seen with TLS on a loaded machine, FAULTS).
    /// In lockstep at most one state and its answers are in flight, far below the sockets'
    /// buffers, so two processes cannot block on each other.
    Lossless,
}

impl Delivery {
    /// The delivery a process on `clock` needs: lossless in lockstep, latest in real time.
    pub fn for_clock(clock: Clock) -> Self {
        Self::for_lockstep(clock.is_lockstep())
    }

    /// [`Delivery::Lossless`] if `lockstep`, else [`Delivery::Latest`].
    pub fn for_lockstep(lockstep: bool) -> Self {
        if lockstep {
            Delivery::Lossless
        } else {
            Delivery::Latest
        }
    }

    fn congestion_control(self) -> CongestionControl {
        match self {
            Delivery::Latest => CongestionControl::Drop,
            Delivery::Lossless => CongestionControl::Block,
        }
    }
}

/// A publisher of one message type on one key: JSON with `application/json` encoding,
/// real-time priority, express, and `delivery`'s congestion control.
pub async fn publisher(
    session: &Session,
    key: String,
    delivery: Delivery,
) -> Result<Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(delivery.congestion_control())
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

/// Publishes one message from synchronous code (a subscriber's callback). A real-time
/// publisher's put never waits ([`Delivery::Latest`]); a lockstep one's waits for its link to
/// take the message ([`Delivery::Lossless`]), which a callback may do: the node's lock lets
/// the runtime drive the socket meanwhile (`crate::runtime::lock`).
pub fn put_now<M: Message>(p: &Publisher<'_>, msg: &M) -> Result<()> {
    use zenoh::Wait;
    // A chaos run's message loss (crate::fault): the message is lost as on the wire.
    if crate::fault::drops(p.key_expr().as_str()) {
        return Ok(());
    }
    let bytes = msg.to_json();
    if crate::flight::armed() {
        crate::flight::published(p.key_expr().as_str(), &bytes);
    }
    p.put(bytes)
        .wait()
        .map_err(NetError::zenoh(format!("put on {}", p.key_expr())))
}
