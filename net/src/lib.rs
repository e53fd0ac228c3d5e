//! The network adapter of every CDPR process: Zenoh session configuration (peer mode with
//! explicit endpoints and multicast scouting off by default; client or router for a lab network),
//! JSON payloads with a declared encoding and a schema check, liveliness tokens, and the clock.
//!
//! Nothing here knows about control; the processes' logic lives in libraries without Zenoh.
#![warn(missing_docs)]

use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use cdpr_proto::keys::{Keys, Role};
use cdpr_proto::msg::{Message, MessageError};
use serde::{Deserialize, Serialize};
use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Sample, SampleKind};

/// How a process joins the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Peer to peer (default; no router needed). Every peer should listen, so that gossip builds
    /// a full mesh.
    #[default]
    Peer,
    /// Client of a router (`connect` names the router).
    Client,
    /// A router itself.
    Router,
}

/// Network settings of one process. Environment variables override them in Zenoh's style:
/// `CDPR_MODE`, `CDPR_LISTEN` and `CDPR_CONNECT` (comma-separated endpoints), `CDPR_PREFIX`,
/// `CDPR_LEASE_MS`, `CDPR_LOW_LATENCY`, `CDPR_GOSSIP`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Peer, client or router.
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (never every interface by default).
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Prefix of every key.
    pub prefix: String,
    /// Link lease, ms: a peer that stops answering is declared gone after this (Zenoh's default
    /// is 10 s; the stop logic needs it short).
    pub lease_ms: u64,
    /// Keep-alive messages per lease.
    pub keep_alive: u32,
    /// Zenoh's low-latency unicast transport: a put is written to the socket from the caller's
    /// thread instead of being queued for a transmit task (one thread wake-up less per hop), at
    /// the price of Zenoh's QoS (priorities are not used; both sides must enable it, or the link
    /// falls back to the default transport).
    pub low_latency: bool,
    /// Gossip scouting: peers tell each other the endpoints they know, so that partial
    /// `connect` lists still make a full mesh. A launcher that gives every pair its link turns it
    /// off (two peers racing to open the same link log errors at start).
    pub gossip: bool,
    /// TLS certificate files, reserved for the security work (not used yet).
    pub tls: Option<TlsFiles>,
}

/// TLS file paths (reserved).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFiles {
    /// Root CA certificate.
    pub root_ca: String,
    /// This process's certificate.
    pub cert: String,
    /// Its private key.
    pub key: String,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Peer,
            listen: vec![],
            connect: vec![],
            prefix: cdpr_proto::keys::DEFAULT_PREFIX.to_string(),
            lease_ms: 1000,
            keep_alive: 4,
            low_latency: true,
            gossip: true,
            tls: None,
        }
    }
}

impl NetConfig {
    /// Applies the `CDPR_*` environment overrides.
    pub fn with_env(mut self) -> Result<Self> {
        let list = |v: String| -> Vec<String> {
            v.split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(String::from)
                .collect()
        };
        if let Ok(m) = std::env::var("CDPR_MODE") {
            self.mode = match m.as_str() {
                "peer" => Mode::Peer,
                "client" => Mode::Client,
                "router" => Mode::Router,
                other => bail!("CDPR_MODE = {other:?}: expected peer, client or router"),
            };
        }
        if let Ok(v) = std::env::var("CDPR_LISTEN") {
            self.listen = list(v);
        }
        if let Ok(v) = std::env::var("CDPR_CONNECT") {
            self.connect = list(v);
        }
        if let Ok(v) = std::env::var("CDPR_PREFIX") {
            self.prefix = v;
        }
        if let Ok(v) = std::env::var("CDPR_LEASE_MS") {
            self.lease_ms = v
                .parse()
                .with_context(|| format!("CDPR_LEASE_MS = {v:?}"))?;
        }
        let flag = |name: &str, v: String| match v.as_str() {
            "1" | "true" => Ok(true),
            "0" | "false" => Ok(false),
            other => Err(anyhow::anyhow!(
                "{name} = {other:?}: expected true or false"
            )),
        };
        if let Ok(v) = std::env::var("CDPR_LOW_LATENCY") {
            self.low_latency = flag("CDPR_LOW_LATENCY", v)?;
        }
        if let Ok(v) = std::env::var("CDPR_GOSSIP") {
            self.gossip = flag("CDPR_GOSSIP", v)?;
        }
        Ok(self)
    }

    /// The key expressions under this configuration's prefix.
    pub fn keys(&self) -> Result<Keys> {
        Ok(Keys::new(&self.prefix)?)
    }

    /// The Zenoh configuration.
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        if self.lease_ms < 100 || self.keep_alive == 0 {
            bail!("lease_ms must be >= 100 and keep_alive >= 1");
        }
        let mut c = zenoh::Config::default();
        let mode = match self.mode {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        };
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v)
                .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
        };
        set(&mut c, "mode", format!("{mode:?}"))?;
        set(
            &mut c,
            "listen/endpoints",
            serde_json::to_string(&self.listen)?,
        )?;
        set(
            &mut c,
            "connect/endpoints",
            serde_json::to_string(&self.connect)?,
        )?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", self.gossip.to_string())?;
        // Of two peers that learn of each other by gossip, only one opens the link (a redundant
        // second link would be opened and closed again).
        set(
            &mut c,
            "scouting/gossip/autoconnect_strategy",
            "\"greater-zid\"".into(),
        )?;
        set(&mut c, "transport/link/tx/lease", self.lease_ms.to_string())?;
        set(
            &mut c,
            "transport/link/tx/keep_alive",
            self.keep_alive.to_string(),
        )?;
        if self.low_latency {
            set(&mut c, "transport/unicast/lowlatency", "true".into())?;
            set(&mut c, "transport/unicast/qos/enabled", "false".into())?;
        }
        Ok(c)
    }

    /// Opens a session.
    pub async fn open(&self) -> Result<Session> {
        zenoh::open(self.zenoh_config()?)
            .await
            .map_err(|e| anyhow::anyhow!("cannot open the zenoh session: {e}"))
    }
}

/// Seconds since the UNIX epoch: the shared clock of real-time mode (NTP or PTP on a lab
/// network; one clock on localhost).
pub fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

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
        .map_err(|e| anyhow::anyhow!("cannot declare a publisher on {key}: {e}"))
}

/// Publishes one message from async code (the same as [`put_now`]: a put does not wait).
pub async fn put<M: Message>(p: &Publisher<'_>, msg: &M) -> Result<()> {
    put_now(p, msg)
}

/// Publishes one message from synchronous code (a subscriber's callback). A put never blocks
/// here: the publishers drop rather than wait under congestion.
pub fn put_now<M: Message>(p: &Publisher<'_>, msg: &M) -> Result<()> {
    use zenoh::Wait;
    p.put(msg.to_json())
        .wait()
        .map_err(|e| anyhow::anyhow!("put on {}: {e}", p.key_expr()))
}

/// Zenoh's runtimes (receive, transmit, accept, network tasks) handed over to its application
/// runtime of one worker: a message is received, handled by a callback subscriber and answered
/// on one thread, instead of waking a receive thread, a channel's reader and a transmit thread in
/// turn. On two cores shared by six processes every avoided wake-up is latency (`cdpr bench`).
pub const ZENOH_RUNTIME_ONE_THREAD: &str =
    "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app))";

/// Sets `ZENOH_RUNTIME` to [`ZENOH_RUNTIME_ONE_THREAD`] unless it is set. Call it first thing in
/// `main`, before any thread exists (Zenoh reads it when it first starts).
pub fn one_zenoh_thread() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        // SAFETY: called at the start of `main`, before this process starts any thread, so
        // nothing reads the environment concurrently.
        unsafe { std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_ONE_THREAD) };
    }
}

/// Runs a process's async main on a tokio runtime of one worker, with Zenoh's runtimes on one
/// thread of their own ([`ZENOH_RUNTIME_ONE_THREAD`]) unless `ZENOH_RUNTIME` says otherwise.
/// Call it first thing in `main`, before any thread exists.
pub fn block_on<F: std::future::Future>(main: F) -> Result<F::Output> {
    one_zenoh_thread();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    Ok(rt.block_on(main))
}

/// Decodes a sample's payload as message `M` (JSON, schema, values checked).
pub fn decode<M: Message>(sample: &Sample) -> Result<M, MessageError> {
    M::from_json(&sample.payload().to_bytes())
}

/// Declares this process's liveliness token.
pub async fn announce(
    session: &Session,
    keys: &Keys,
    role: Role,
) -> Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(keys.alive(role))
        .await
        .map_err(|e| {
            anyhow::anyhow!(
                "cannot declare the liveliness token of {}: {e}",
                role.name()
            )
        })
}

/// A peer appeared or vanished, from a liveliness sample.
pub fn peer_event(keys: &Keys, sample: &Sample) -> Option<(Role, bool)> {
    let role = keys.role_of(sample.key_expr().as_str())?;
    Some((role, sample.kind() == SampleKind::Put))
}

/// The network flags every node takes; they override the configuration file and the
/// environment.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NetArgs {
    /// Key prefix.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
}

impl NetArgs {
    /// `base` with the `CDPR_*` environment, then these flags, applied.
    pub fn apply(self, base: NetConfig) -> Result<NetConfig> {
        let mut net = base.with_env()?;
        if let Some(p) = self.prefix {
            net.prefix = p;
        }
        if !self.listen.is_empty() {
            net.listen = self.listen;
        }
        if !self.connect.is_empty() {
            net.connect = self.connect;
        }
        Ok(net)
    }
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
    session
        .declare_subscriber(key.clone())
        .callback(callback)
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))
}

/// The subscriber [`subscribe`] and [`watch_peers`] return: samples queue in a FIFO channel.
pub type Subscriber = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<Sample>>;

/// A subscriber with the default (FIFO) handler.
pub async fn subscribe(session: &Session, key: String) -> Result<Subscriber> {
    session
        .declare_subscriber(key.clone())
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))
}

/// A subscriber to every liveliness token of this CDPR, including those already declared.
pub async fn watch_peers(session: &Session, keys: &Keys) -> Result<Subscriber> {
    session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("cannot watch the liveliness tokens: {e}"))
}

/// The roles whose liveliness tokens the network answers for now (a liveliness query, waiting
/// at most `timeout` for the replies). A second source beside [`watch_peers`]' events: a
/// process waiting for its peers asks again instead of trusting that no event was missed.
pub async fn alive_now(
    session: &Session,
    keys: &Keys,
    timeout: std::time::Duration,
) -> Result<std::collections::BTreeSet<Role>> {
    let replies = session
        .liveliness()
        .get(keys.alive_all())
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("cannot query the liveliness tokens: {e}"))?;
    let mut alive = std::collections::BTreeSet::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Some(role) = keys.role_of(sample.key_expr().as_str())
        {
            alive.insert(role);
        }
    }
    Ok(alive)
}

/// How many Zenoh peers this session has a link to now (for diagnostics).
pub async fn linked_peers(session: &Session) -> usize {
    session.info().peers_zid().await.count()
}

/// Parses a `--clock` value: `realtime` (false) or `lockstep` (true).
pub fn parse_lockstep(clock: &str) -> Result<bool> {
    match clock {
        "realtime" => Ok(false),
        "lockstep" => Ok(true),
        other => bail!("--clock {other:?}: expected realtime or lockstep"),
    }
}

/// Initialises logging from `RUST_LOG` (default: errors only).
pub fn init_log() {
    zenoh::init_log_from_env_or("error");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_peer_without_scouting_and_with_a_short_lease() {
        let c = NetConfig {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..NetConfig::default()
        };
        let z = c.zenoh_config().unwrap();
        let json = format!("{z}");
        assert!(json.contains("\"peer\""), "{json}");
        assert!(c.keys().unwrap().state().starts_with("cdpr/default/"));
        let bad = NetConfig {
            lease_ms: 10,
            ..NetConfig::default()
        };
        assert!(bad.zenoh_config().is_err());
    }

    #[test]
    fn a_liveliness_query_finds_the_tokens_of_linked_peers_only() {
        block_on(async {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .unwrap()
                .local_addr()
                .unwrap()
                .port();
            let endpoint = format!("tcp/127.0.0.1:{port}");
            let config = |listen: Vec<String>, connect: Vec<String>| NetConfig {
                prefix: format!("cdpr/net-test-{port}"),
                listen,
                connect,
                ..NetConfig::default()
            };
            let a = config(vec![endpoint.clone()], vec![]);
            let keys = a.keys().unwrap();
            let coordinator = a.open().await.unwrap();
            let _token = announce(&coordinator, &keys, Role::Coordinator)
                .await
                .unwrap();
            let sim = config(vec!["tcp/127.0.0.1:0".into()], vec![endpoint])
                .open()
                .await
                .unwrap();
            // The link comes up in the background: ask until it answers (or give up).
            let mut seen = Default::default();
            for _ in 0..50 {
                seen = alive_now(&sim, &keys, std::time::Duration::from_millis(200))
                    .await
                    .unwrap();
                if !seen.is_empty() {
                    break;
                }
            }
            assert_eq!(
                seen.into_iter().collect::<Vec<_>>(),
                vec![Role::Coordinator]
            );
            assert_eq!(linked_peers(&sim).await, 1);
            // Another CDPR's prefix sees nothing of this one.
            let other = Keys::new("cdpr/someone-else").unwrap();
            let none = alive_now(&sim, &other, std::time::Duration::from_millis(200))
                .await
                .unwrap();
            assert!(none.is_empty());
        })
        .unwrap();
    }
}
