//! The process's runtimes: tokio with one worker, Zenoh's own tasks handed over to it, and
//! logging.

use crate::error::{NetError, Result};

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
        .map_err(NetError::Runtime)?;
    Ok(rt.block_on(main))
}

/// Initialises logging from `RUST_LOG` (default: errors only).
pub fn init_log() {
    zenoh::init_log_from_env_or("error");
}

/// A node's entry point: parses its command line `C` from `args` (the first is the program's
/// name) and runs its async `main` on [`block_on`]'s runtime. Call it first thing in `main`.
pub fn run_node<C, I, T, F, Fut>(args: I, main: F) -> Result<Fut::Output>
where
    C: clap::Parser,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
    F: FnOnce(C) -> Fut,
    Fut: std::future::Future,
{
    crate::fault::install()?;
    crate::flight::install()?;
    let out = block_on(main(C::parse_from(args)));
    crate::flight::finish();
    out
}

/// How long a node waits for its session to close at exit, s.
pub const CLOSE_TIMEOUT_S: f64 = 2.0;

/// Closes a node's session at exit, best effort: the node's work is done (its bases at rest,
/// its summary written), and the peers learn of its going when its links close with the
/// process anyway, so a close that does not finish within [`CLOSE_TIMEOUT_S`] (peers shutting
/// down at the same time) is a warning, not a failure of the node.
pub async fn close(session: zenoh::Session, who: &str) {
    let t = std::time::Duration::from_secs_f64(CLOSE_TIMEOUT_S);
    match tokio::time::timeout(t, session.close()).await {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            eprintln!(
                "warning: {who}: the Zenoh session did not close cleanly ({e}); exiting anyway"
            )
        }
        Err(_) => eprintln!(
            "warning: {who}: the Zenoh session did not close within {CLOSE_TIMEOUT_S} s; exiting anyway"
        ),
    }
}

/// Locks a node's state, shared by its Zenoh callbacks and its main loop, without stalling
/// Zenoh.
///
/// A callback runs on a worker of Zenoh's runtime, and a put on a low-latency link writes from
/// the caller's thread, waiting (`block_in_place`) on the runtime to drive the socket when the
/// write cannot finish at once. A callback that held the state's lock while it put, and a second
/// callback that blocked on that lock on the runtime's only other worker, left nobody to drive
/// the socket: the put never finished and the agent hung for good (a distributed lockstep run
/// with a recorder, a slow reader, stalled this way). Where the lock is taken, the wait is
/// therefore itself a `block_in_place`: the worker hands its work to another thread first.
pub fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    use std::sync::TryLockError;
    match m.try_lock() {
        Ok(g) => g,
        // A handler that panicked leaves the state as it was: the next event carries on.
        Err(TryLockError::Poisoned(p)) => p.into_inner(),
        Err(TryLockError::WouldBlock) => {
            tokio::task::block_in_place(|| m.lock().unwrap_or_else(|p| p.into_inner()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two callbacks of a one-worker runtime: one holds the lock while it waits on the runtime
    /// (a timer stands in for the socket a put waits on), the other wants the lock. With a plain
    /// `Mutex::lock` the second blocks the only worker, the timer never fires and both hang
    /// (the work runs on a thread of its own, so a hang fails the test instead of stalling it).
    #[test]
    fn a_contended_lock_leaves_the_runtime_running() {
        let (done, finished) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .unwrap();
            let state = std::sync::Arc::new(std::sync::Mutex::new(0u32));
            let handle = rt.handle().clone();
            let (s1, s2) = (state.clone(), state.clone());
            let first = rt.spawn(async move {
                let mut g = lock(&s1);
                // As a low-latency put: wait on the runtime from a worker, holding the lock.
                tokio::task::block_in_place(|| {
                    handle.block_on(tokio::time::sleep(std::time::Duration::from_millis(50)))
                });
                *g += 1;
            });
            let second = rt.spawn(async move {
                tokio::time::sleep(std::time::Duration::from_millis(5)).await;
                *lock(&s2) += 1;
            });
            rt.block_on(async {
                first.await.unwrap();
                second.await.unwrap();
            });
            let n = *state.lock().unwrap();
            done.send(n).unwrap();
        });
        let n = finished
            .recv_timeout(std::time::Duration::from_secs(10))
            .expect("the runtime stalled: a callback blocked on the lock held its only worker");
        assert_eq!(n, 2);
    }
}
