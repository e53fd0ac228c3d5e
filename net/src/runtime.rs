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
    block_on(main(C::parse_from(args)))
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
