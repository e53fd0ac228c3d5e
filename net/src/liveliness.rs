//! Liveliness: each process declares a token under its role's key; the others watch the tokens
//! (events) and query them (a second source, for a process that waits for its peers).

use cdpr_proto::keys::{Keys, Role};
use zenoh::Session;
use zenoh::sample::{Sample, SampleKind};

use crate::error::{NetError, Result};
use crate::subscribe::Subscriber;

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
        .map_err(NetError::zenoh(format!(
            "cannot declare the liveliness token of {}",
            role.name()
        )))
}

/// A peer appeared or vanished, from a liveliness sample.
pub fn peer_event(keys: &Keys, sample: &Sample) -> Option<(Role, bool)> {
    let role = keys.role_of(sample.key_expr().as_str())?;
    Some((role, sample.kind() == SampleKind::Put))
}

/// A subscriber to every liveliness token of this CDPR, including those already declared.
pub async fn watch_peers(session: &Session, keys: &Keys) -> Result<Subscriber> {
    session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .history(true)
        .with(zenoh::handlers::RingChannel::new(crate::subscribe::QUEUE))
        .await
        .map_err(NetError::zenoh("cannot watch the liveliness tokens"))
}

/// Calls `on_event(role, alive)` on Zenoh's receiving thread for every token of this CDPR that
/// appears or vanishes, those already declared included (nothing queues; the callback must not
/// block).
pub async fn watch_peers_with<F>(
    session: &Session,
    keys: &Keys,
    on_event: F,
) -> Result<zenoh::pubsub::Subscriber<()>>
where
    F: Fn(Role, bool) + Send + Sync + 'static,
{
    let keys2 = keys.clone();
    session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .history(true)
        .callback(move |s| {
            if let Some((role, alive)) = peer_event(&keys2, &s) {
                on_event(role, alive);
            }
        })
        .await
        .map_err(NetError::zenoh("cannot watch the liveliness tokens"))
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
        .map_err(NetError::zenoh("cannot query the liveliness tokens"))?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::block_on;
    use crate::config::NetConfig;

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
