//! A TCP proxy on one link of the mesh: the process that opens the link connects to the proxy,
//! which connects on to the process that listens. With gossip off every pair of processes has
//! exactly one link, the one its arguments name, so nothing bypasses the proxy.
//!
//! The kernel here has no `netem` and no packet filter (FACTS.md), so the faults a network
//! would make come from here, on the byte stream:
//! - [`LinkMode::Pass`] with a [`Shape`]: each chunk read is written on after its delay (plus a
//!   uniform jitter; the order is kept, as TCP keeps it) and no faster than the rate limit;
//! - [`LinkMode::Blackhole`]: the connections stay up, bytes are read and discarded; new
//!   connections are accepted and black-holed too. A stream that lost bytes is broken for
//!   Zenoh's framing, so healing resets those connections (the peers reconnect);
//! - [`LinkMode::Down`]: every connection closed, new ones closed at once (a cut cable seen by a
//!   peer that tries to reconnect);
//! - [`LinkProxy::reset`]: every connection closed once, new ones welcome.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::AbortHandle;
use tokio::time::Instant;

/// How a passing link delays and throttles its bytes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Shape {
    /// Mean delay of each chunk.
    pub delay: Duration,
    /// Half-width of the uniform jitter around the delay.
    pub jitter: Duration,
    /// Rate limit in each direction, bytes per second (`None`: unlimited).
    pub rate_bytes_per_s: Option<f64>,
}

/// What the link does now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkMode {
    /// Bytes go through, shaped.
    Pass(Shape),
    /// Bytes are accepted and discarded; the connections stay up.
    Blackhole,
    /// No connection: existing ones closed, new ones closed on arrival.
    Down,
}

impl Default for LinkMode {
    fn default() -> Self {
        LinkMode::Pass(Shape::default())
    }
}

/// Counters of one proxy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProxyStats {
    /// Connections accepted and joined to the target.
    pub connections: u64,
    /// Connections closed by a reset, a cut or a heal.
    pub resets: u64,
    /// Bytes written on.
    pub forwarded_bytes: u64,
    /// Bytes read and discarded (black hole).
    pub discarded_bytes: u64,
}

struct Conn {
    tasks: Vec<AbortHandle>,
    /// Bytes of this connection were discarded: its streams are broken.
    lost: Arc<AtomicBool>,
}

impl Conn {
    fn finished(&self) -> bool {
        self.tasks.iter().all(AbortHandle::is_finished)
    }
    fn abort(&self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

struct Shared {
    target: SocketAddr,
    mode: Mutex<LinkMode>,
    conns: Mutex<Vec<Conn>>,
    rng: Mutex<ChaCha8Rng>,
    connections: AtomicU64,
    resets: AtomicU64,
    forwarded: AtomicU64,
    discarded: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Shared {
    fn mode(&self) -> LinkMode {
        *lock(&self.mode)
    }

    /// Closes the connections `which` selects.
    fn close(&self, which: impl Fn(&Conn) -> bool) {
        let mut conns = lock(&self.conns);
        conns.retain(|c| !c.finished());
        conns.retain(|c| {
            if which(c) {
                c.abort();
                self.resets.fetch_add(1, Ordering::Relaxed);
                false
            } else {
                true
            }
        });
    }

    /// The delay of the next chunk: `delay` plus a uniform draw in `[-jitter, jitter]`.
    fn draw_delay(&self, shape: &Shape) -> Duration {
        if shape.jitter.is_zero() {
            return shape.delay;
        }
        let j = shape.jitter.as_secs_f64();
        let d = shape.delay.as_secs_f64() + lock(&self.rng).random_range(-j..=j);
        Duration::from_secs_f64(d.max(0.0))
    }
}

/// A proxy on one link: listens on a loopback port of its own and forwards to `target`.
pub struct LinkProxy {
    port: u16,
    shared: Arc<Shared>,
    accept: AbortHandle,
}

impl LinkProxy {
    /// Starts a proxy to `target` on a free loopback port (call it inside a tokio runtime);
    /// `seed` seeds the jitter.
    pub async fn start(target: SocketAddr, seed: u64) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let port = listener.local_addr()?.port();
        let shared = Arc::new(Shared {
            target,
            mode: Mutex::new(LinkMode::default()),
            conns: Mutex::new(Vec::new()),
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
            connections: AtomicU64::new(0),
            resets: AtomicU64::new(0),
            forwarded: AtomicU64::new(0),
            discarded: AtomicU64::new(0),
        });
        let accept = tokio::spawn(accept_loop(listener, shared.clone())).abort_handle();
        Ok(Self {
            port,
            shared,
            accept,
        })
    }

    /// The port the opening side connects to.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Where it forwards to.
    pub fn target(&self) -> SocketAddr {
        self.shared.target
    }

    /// The mode now.
    pub fn mode(&self) -> LinkMode {
        self.shared.mode()
    }

    /// Changes what the link does. Going down closes every connection; passing again after a
    /// black hole closes the connections that lost bytes.
    pub fn set(&self, mode: LinkMode) {
        *lock(&self.shared.mode) = mode;
        match mode {
            LinkMode::Down => self.shared.close(|_| true),
            LinkMode::Pass(_) => self.shared.close(|c| c.lost.load(Ordering::SeqCst)),
            LinkMode::Blackhole => {}
        }
    }

    /// Closes every connection now (they may reconnect).
    pub fn reset(&self) {
        self.shared.close(|_| true);
    }

    /// The counters.
    pub fn stats(&self) -> ProxyStats {
        let s = &self.shared;
        ProxyStats {
            connections: s.connections.load(Ordering::Relaxed),
            resets: s.resets.load(Ordering::Relaxed),
            forwarded_bytes: s.forwarded.load(Ordering::Relaxed),
            discarded_bytes: s.discarded.load(Ordering::Relaxed),
        }
    }
}

impl Drop for LinkProxy {
    fn drop(&mut self) {
        self.accept.abort();
        self.shared.close(|_| true);
    }
}

async fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    loop {
        let Ok((client, _)) = listener.accept().await else {
            continue;
        };
        if shared.mode() == LinkMode::Down {
            drop(client);
            continue;
        }
        let Ok(server) = TcpStream::connect(shared.target).await else {
            continue;
        };
        let _ = client.set_nodelay(true);
        let _ = server.set_nodelay(true);
        shared.connections.fetch_add(1, Ordering::Relaxed);
        let lost = Arc::new(AtomicBool::new(false));
        let (cr, cw) = client.into_split();
        let (sr, sw) = server.into_split();
        let mut tasks = Vec::new();
        for (r, w) in [(cr, sw), (sr, cw)] {
            let (tx, rx) = mpsc::unbounded_channel();
            tasks.push(tokio::spawn(read_side(r, tx, shared.clone(), lost.clone())).abort_handle());
            tasks.push(tokio::spawn(write_side(w, rx, shared.clone())).abort_handle());
        }
        let mut conns = lock(&shared.conns);
        conns.retain(|c| !c.finished());
        conns.push(Conn { tasks, lost });
    }
}

/// Reads chunks and hands them on with the time each is due, or discards them.
async fn read_side(
    mut r: OwnedReadHalf,
    tx: mpsc::UnboundedSender<(Instant, Vec<u8>)>,
    shared: Arc<Shared>,
    lost: Arc<AtomicBool>,
) {
    let mut buf = vec![0u8; 64 * 1024];
    let mut last_due = Instant::now();
    loop {
        let n = match r.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        match shared.mode() {
            LinkMode::Pass(shape) => {
                let now = Instant::now();
                let mut due = (now + shared.draw_delay(&shape)).max(last_due);
                if let Some(rate) = shape.rate_bytes_per_s {
                    // The chunk leaves once the previous ones have, at the rate.
                    due = due.max(last_due) + Duration::from_secs_f64(n as f64 / rate);
                }
                last_due = due;
                if tx.send((due, buf[..n].to_vec())).is_err() {
                    return;
                }
            }
            LinkMode::Blackhole | LinkMode::Down => {
                lost.store(true, Ordering::SeqCst);
                shared.discarded.fetch_add(n as u64, Ordering::Relaxed);
            }
        }
    }
}

/// Writes each chunk when it is due.
async fn write_side(
    mut w: OwnedWriteHalf,
    mut rx: mpsc::UnboundedReceiver<(Instant, Vec<u8>)>,
    shared: Arc<Shared>,
) {
    while let Some((due, bytes)) = rx.recv().await {
        tokio::time::sleep_until(due).await;
        if w.write_all(&bytes).await.is_err() {
            return;
        }
        shared
            .forwarded
            .fetch_add(bytes.len() as u64, Ordering::Relaxed);
    }
    let _ = w.shutdown().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An echo server on the loopback.
    async fn echo() -> SocketAddr {
        let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = l.local_addr().unwrap();
        tokio::spawn(async move {
            while let Ok((mut s, _)) = l.accept().await {
                tokio::spawn(async move {
                    let mut buf = [0u8; 4096];
                    while let Ok(n) = s.read(&mut buf).await {
                        if n == 0 || s.write_all(&buf[..n]).await.is_err() {
                            break;
                        }
                    }
                });
            }
        });
        addr
    }

    async fn round_trip(s: &mut TcpStream, msg: &[u8]) -> std::io::Result<Duration> {
        let t = Instant::now();
        s.write_all(msg).await?;
        let mut back = vec![0u8; msg.len()];
        s.read_exact(&mut back).await?;
        assert_eq!(back, msg);
        Ok(t.elapsed())
    }

    #[tokio::test]
    async fn passes_delays_blackholes_heals_and_cuts() {
        let proxy = LinkProxy::start(echo().await, 1).await.unwrap();
        let addr: SocketAddr = ([127, 0, 0, 1], proxy.port()).into();
        let mut s = TcpStream::connect(addr).await.unwrap();
        round_trip(&mut s, b"hello").await.unwrap();

        // 30 ms each way: a round trip through the proxy twice takes at least 60 ms.
        proxy.set(LinkMode::Pass(Shape {
            delay: Duration::from_millis(30),
            ..Shape::default()
        }));
        let rtt = round_trip(&mut s, b"slow").await.unwrap();
        assert!(rtt >= Duration::from_millis(60), "{rtt:?}");

        // Black hole: the connection stays up, nothing comes back.
        proxy.set(LinkMode::Blackhole);
        s.write_all(b"into the void").await.unwrap();
        let mut buf = [0u8; 16];
        let r = tokio::time::timeout(Duration::from_millis(200), s.read(&mut buf)).await;
        assert!(r.is_err(), "nothing may arrive from a black hole: {r:?}");
        assert!(proxy.stats().discarded_bytes >= 13);

        // Healing resets the broken connection; a new one passes.
        proxy.set(LinkMode::default());
        let r = tokio::time::timeout(Duration::from_secs(2), s.read(&mut buf)).await;
        assert!(
            matches!(r, Ok(Ok(0)) | Ok(Err(_))),
            "the broken stream is closed: {r:?}"
        );
        let mut s = TcpStream::connect(addr).await.unwrap();
        round_trip(&mut s, b"again").await.unwrap();

        // Down: the open connection closes, a new one is closed on arrival.
        proxy.set(LinkMode::Down);
        let r = tokio::time::timeout(Duration::from_secs(2), s.read(&mut buf)).await;
        assert!(matches!(r, Ok(Ok(0)) | Ok(Err(_))), "{r:?}");
        let mut s = TcpStream::connect(addr).await.unwrap();
        assert!(round_trip(&mut s, b"x").await.is_err());
        let stats = proxy.stats();
        assert_eq!(
            stats.connections, 2,
            "the one that came while down was never joined"
        );
        assert!(stats.resets >= 2, "{stats:?}");
    }

    #[tokio::test]
    async fn the_rate_limit_spaces_the_bytes_and_jitter_keeps_their_order() {
        let proxy = LinkProxy::start(echo().await, 2).await.unwrap();
        let addr: SocketAddr = ([127, 0, 0, 1], proxy.port()).into();
        let mut s = TcpStream::connect(addr).await.unwrap();
        // 20 kB/s each way: 2 kB out and back take at least about 2 x 100 ms.
        proxy.set(LinkMode::Pass(Shape {
            rate_bytes_per_s: Some(20_000.0),
            ..Shape::default()
        }));
        let msg: Vec<u8> = (0..2000u32).map(|i| (i % 251) as u8).collect();
        let rtt = round_trip(&mut s, &msg).await.unwrap();
        assert!(rtt >= Duration::from_millis(150), "{rtt:?}");
        proxy.set(LinkMode::Pass(Shape {
            delay: Duration::from_millis(5),
            jitter: Duration::from_millis(5),
            rate_bytes_per_s: None,
        }));
        for k in 0..50u8 {
            round_trip(&mut s, &[k, k.wrapping_mul(7), 3])
                .await
                .unwrap();
        }
    }
}
