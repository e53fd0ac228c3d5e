//! `cdpr router`: the one endpoint a monitoring client needs, and the lab network's router.
//!
//! In the localhost mesh every process has a direct link to every other (the control loop's
//! path), and peers do not forward for each other, so a client linked to one process sees only
//! that process's messages. The launcher therefore starts a Zenoh router that links to every
//! process of the mesh and listens on one more endpoint, the **monitor endpoint**: a client
//! (Python, a dashboard, `cdpr record --client`) connected there sees every key and every
//! message. The router is off the control path: the processes keep their direct links, and a
//! router never relays between two peers ([`cdpr_net::NetConfig::zenoh_config`]), so nothing
//! arrives twice and no command takes a hop more. Until a client subscribes, no process sends
//! it anything (Zenoh routes by declared interest).
//!
//! In the lab layout (`cdpr run --distributed --topology lab`) the same router is the lab
//! network's: the agents, the coordinator and the sim are its clients.
//!
//! The router runs the processes' transport, Zenoh's low-latency one, and so must its
//! clients (`transport/unicast/lowlatency: true`, `transport/unicast/qos/enabled: false`;
//! docs/PROTOCOL.md): measured here, every link whose two ends disagree on it lost messages
//! under load (a client with Zenoh's default settings received 45% of a router's messages; a
//! router with the default transport, 1 of the coordinator's 400 commands per base), and with
//! the same transport at both ends of every link a monitoring client received every one.

use anyhow::{Result, bail};
use cdpr_net::{Mode, NetConfig};

/// The router's network settings: router mode, the low-latency transport as every process,
/// gossip off (the launcher gives it every link), the `CDPR_*` environment (TLS: `CDPR_TLS_*`;
/// `CDPR_LISTEN`, `CDPR_CONNECT` where no flag gives them) applied first; the
/// prefix only names what it serves in its log (a router forwards every key).
pub fn config(
    prefix: Option<&str>,
    listen: Vec<String>,
    connect: Vec<String>,
) -> Result<NetConfig> {
    let base = NetConfig::default().with_env()?;
    let or_env = |given: Vec<String>, env: &[String]| {
        if given.is_empty() {
            env.to_vec()
        } else {
            given
        }
    };
    let listen = or_env(listen, &base.listen);
    if listen.is_empty() {
        bail!("cdpr router: give --listen ENDPOINT (or CDPR_LISTEN): where its clients connect");
    }
    Ok(NetConfig {
        mode: Mode::Router,
        prefix: prefix.map_or_else(|| base.prefix.clone(), String::from),
        connect: or_env(connect, &base.connect),
        listen,
        gossip: false,
        ..base
    })
}

/// Runs a router until SIGINT or SIGTERM; unless `quiet`, says where it listens.
pub fn run(net: NetConfig, quiet: bool) -> Result<()> {
    cdpr_net::block_on(async move {
        let session = net.open().await?;
        if !quiet {
            eprintln!(
                "router {} listening on {} (prefix {})",
                session.zid(),
                net.listen.join(", "),
                net.prefix
            );
        }
        use tokio::signal::unix::{SignalKind, signal};
        let mut int = signal(SignalKind::interrupt())?;
        let mut term = signal(SignalKind::terminate())?;
        tokio::select! {
            _ = int.recv() => {}
            _ = term.recv() => {}
        }
        cdpr_net::close(session, "router").await;
        Ok(())
    })?
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_router_needs_somewhere_to_listen_and_never_relays_between_peers() {
        let e = config(None, vec![], vec![]).unwrap_err();
        assert!(e.to_string().contains("--listen"), "{e}");
        let net = config(
            Some("cdpr/lab-a"),
            vec!["tcp/127.0.0.1:7447".into()],
            vec!["tcp/127.0.0.1:7448".into()],
        )
        .unwrap();
        assert_eq!(net.mode, Mode::Router);
        assert_eq!(net.prefix, "cdpr/lab-a");
        // The processes' transport, so that no link has ends that disagree on it.
        assert_eq!(net.low_latency, NetConfig::default().low_latency);
        let z = net.zenoh_config().unwrap();
        assert_eq!(
            z.get_json("routing/router/peers_failover_brokering")
                .unwrap(),
            "false",
            "a router that relays between peers delivers twice"
        );
    }
}
