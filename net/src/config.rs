//! How a process joins the Zenoh network: peer mode with explicit endpoints and multicast
//! scouting off by default, client or router for a lab network; the `CDPR_*` environment
//! overrides; the Zenoh configuration built from them.

use cdpr_proto::keys::Keys;
use serde::{Deserialize, Serialize};
use zenoh::Session;

use crate::error::{NetError, Result};

/// A list of endpoints as the JSON array Zenoh's configuration takes.
fn list_json(endpoints: &[String]) -> String {
    serde_json::Value::from(endpoints.to_vec()).to_string()
}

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
    /// Mutual TLS on every link and access control by certificate name
    /// ([`crate::security`]); every endpoint is then `tls/HOST:PORT`.
    pub tls: Option<TlsFiles>,
}

/// The certificate files of one process (`cdpr certs` writes them).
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
                other => {
                    return Err(NetError::Env {
                        var: "CDPR_MODE",
                        value: other.to_string(),
                        expected: "peer, client or router",
                    });
                }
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
            self.lease_ms = v.parse().map_err(|_| NetError::Env {
                var: "CDPR_LEASE_MS",
                value: v.clone(),
                expected: "a whole number of milliseconds",
            })?;
        }
        let flag = |var: &'static str, v: String| match v.as_str() {
            "1" | "true" => Ok(true),
            "0" | "false" => Ok(false),
            _ => Err(NetError::Env {
                var,
                value: v,
                expected: "true or false",
            }),
        };
        if let Ok(v) = std::env::var("CDPR_LOW_LATENCY") {
            self.low_latency = flag("CDPR_LOW_LATENCY", v)?;
        }
        if let Ok(v) = std::env::var("CDPR_GOSSIP") {
            self.gossip = flag("CDPR_GOSSIP", v)?;
        }
        let tls = (
            std::env::var("CDPR_TLS_ROOT_CA"),
            std::env::var("CDPR_TLS_CERT"),
            std::env::var("CDPR_TLS_KEY"),
        );
        match tls {
            (Ok(root_ca), Ok(cert), Ok(key)) => self.tls = Some(TlsFiles { root_ca, cert, key }),
            (Err(_), Err(_), Err(_)) => {}
            _ => {
                return Err(NetError::Env {
                    var: "CDPR_TLS_ROOT_CA",
                    value: "(some of CDPR_TLS_ROOT_CA, CDPR_TLS_CERT, CDPR_TLS_KEY)".into(),
                    expected: "all three of CDPR_TLS_ROOT_CA, CDPR_TLS_CERT and CDPR_TLS_KEY, or none",
                });
            }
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
            return Err(NetError::Lease {
                lease_ms: self.lease_ms,
                keep_alive: self.keep_alive,
            });
        }
        let mut c = zenoh::Config::default();
        let mode = match self.mode {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        };
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|e| NetError::ZenohConfig {
                key: k.to_string(),
                value: v.clone(),
                reason: e.to_string(),
            })
        };
        set(&mut c, "mode", format!("{mode:?}"))?;
        set(&mut c, "listen/endpoints", list_json(&self.listen))?;
        set(&mut c, "connect/endpoints", list_json(&self.connect))?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", self.gossip.to_string())?;
        // Of two peers that learn of each other by gossip, only one opens the link (a redundant
        // second link would be opened and closed again).
        set(
            &mut c,
            "scouting/gossip/autoconnect_strategy",
            "\"greater-zid\"".into(),
        )?;
        // Every sample carries its publisher's timestamp (a recorder keeps it as the message's
        // publish time).
        set(&mut c, "timestamping/enabled", "true".into())?;
        // A link that broke (a restarted peer, a healed partition) is tried again soon and
        // often: a rejoin waits at most half a second for the next try (Zenoh's default backs off
        // from 1 s to 4 s). A process whose peers or router are not up yet keeps trying instead
        // of exiting (a client's default), as a robot that boots first must.
        set(
            &mut c,
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 1.5}".into(),
        )?;
        set(&mut c, "connect/exit_on_failure", "false".into())?;
        if self.mode == Mode::Client {
            // A client's open tries its router once by default (`timeout_ms` 0) and fails when
            // it is not up yet: it keeps trying instead (the process is not started until then,
            // and a signal ends it as any other).
            set(&mut c, "connect/timeout_ms", "-1".into())?;
        }
        set(&mut c, "transport/link/tx/lease", self.lease_ms.to_string())?;
        set(
            &mut c,
            "transport/link/tx/keep_alive",
            self.keep_alive.to_string(),
        )?;
        if self.mode == Mode::Router {
            // A router serves clients (monitoring, recording, perception; the agents in the
            // lab layout) and never relays between two peers: the peers of a mesh have a link
            // of their own, so a relayed copy would arrive twice.
            set(
                &mut c,
                "routing/router/peers_failover_brokering",
                "false".into(),
            )?;
        }
        // On a link with Zenoh's default transport (to a router, or to a client with the
        // default settings) a put takes a batch of the link's queue until the transmit task
        // writes it, and an express message takes one of its own. Without QoS there is one
        // queue of 2 batches (Zenoh's default), and the transmit task runs on the same thread
        // as the callback that puts (`ZENOH_RUNTIME_ONE_THREAD`): an agent's applied velocity
        // and status, then one more message, found no batch and were dropped after 1 ms
        // (measured: 4 to 6 of 600 per key at 50 Hz at the monitor endpoint). 16 batches is
        // Zenoh's largest queue; the low-latency links have no queue.
        set(&mut c, "transport/link/tx/queue/size/data", "16".into())?;
        if self.low_latency {
            set(&mut c, "transport/unicast/lowlatency", "true".into())?;
            set(&mut c, "transport/unicast/qos/enabled", "false".into())?;
        }
        if let Some(tls) = &self.tls {
            // No plain listener or link beside the encrypted ones.
            if let Some(e) = self
                .listen
                .iter()
                .chain(&self.connect)
                .find(|e| !e.starts_with("tls/"))
            {
                return Err(NetError::ZenohConfig {
                    key: "listen/connect".into(),
                    value: e.clone(),
                    reason: "a secure session uses tls/ endpoints only".into(),
                });
            }
            let path = |p: &str| serde_json::Value::from(p).to_string();
            set(
                &mut c,
                "transport/link/tls/root_ca_certificate",
                path(&tls.root_ca),
            )?;
            set(
                &mut c,
                "transport/link/tls/listen_certificate",
                path(&tls.cert),
            )?;
            set(
                &mut c,
                "transport/link/tls/listen_private_key",
                path(&tls.key),
            )?;
            set(
                &mut c,
                "transport/link/tls/connect_certificate",
                path(&tls.cert),
            )?;
            set(
                &mut c,
                "transport/link/tls/connect_private_key",
                path(&tls.key),
            )?;
            set(&mut c, "transport/link/tls/enable_mtls", "true".into())?;
            set(
                &mut c,
                "access_control",
                crate::security::access_control(&self.prefix).to_string(),
            )?;
        }
        Ok(c)
    }

    /// Opens a session.
    pub async fn open(&self) -> Result<Session> {
        zenoh::open(self.zenoh_config()?)
            .await
            .map_err(NetError::zenoh("cannot open the zenoh session"))
    }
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
    fn a_client_keeps_trying_its_router() {
        let c = NetConfig {
            mode: Mode::Client,
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..NetConfig::default()
        };
        let json = format!("{}", c.zenoh_config().unwrap());
        assert!(json.contains("\"timeout_ms\":-1"), "{json}");
        assert!(json.contains("\"exit_on_failure\":false"), "{json}");
    }
}
