//! The flight recorder of a process: every message it publishes and every message it receives,
//! with its key, payload and time, appended to a file of its own by a thread of its own. A run's
//! launcher merges its processes' files into one MCAP recording after the run (`cdpr run
//! --distributed --record`, `cdpr chaos --record`).
//!
//! Why not a recorder that subscribes over the network: measured (`cdpr bench --network-only`,
//! docs/RECORDING.md), one more subscriber of every key makes each publisher write one more copy
//! and wakes one more process every period, which on a loaded machine lengthens the loop's tail
//! latency by tens of percent. Here a message costs its process a copy appended to a buffer
//! (no thread is woken); the writer thread wakes ten times a second and writes at the lowest
//! priority.
//!
//! Armed by `CDPR_FLIGHT_LOG=DIR` in the process's environment: the file is
//! `DIR/<program>-<pid>.flight`, so a restarted process writes a new one. A killed process
//! loses at most what it logged since the last flush ([`FLUSH_EVERY`]); the file up to there
//! stays readable ([`read`] stops at a torn record).
//!
//! # File format
//! The magic [`MAGIC`], then records, each: one byte of [`Direction`], the time (u64,
//! little-endian, ns since the Unix epoch), the key's length (u32 LE) and its UTF-8 bytes, the
//! payload's length (u32 LE) and its bytes.

use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::error::{NetError, Result};

/// The first bytes of a flight log.
pub const MAGIC: &[u8; 8] = b"CDPRFLT1";

/// The environment variable naming the directory of the flight logs.
pub const ENV: &str = "CDPR_FLIGHT_LOG";

/// The longest a logged message waits before it is on disk.
pub const FLUSH_EVERY: Duration = Duration::from_millis(100);

/// A received payload larger than this is logged by its length only, bytes: a rogue peer's
/// 10 MB put must not fill the disk of every process it reaches (the subscriber refuses it
/// anyway).
pub const MAX_LOGGED_PAYLOAD: usize = 64 * 1024;

/// Whether a record is of a message the process sent or one it received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Published by this process; the time is the publish time.
    Published = 0,
    /// Received by this process; the time is when its handler got it.
    Received = 1,
}

/// One record of a flight log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    /// Sent or received.
    pub direction: Direction,
    /// ns since the Unix epoch.
    pub time_ns: u64,
    /// The Zenoh key.
    pub key: String,
    /// The payload as it travelled (cut to nothing above [`MAX_LOGGED_PAYLOAD`]).
    pub payload: Vec<u8>,
}

struct Log {
    /// What was logged since the writer last took it: the hot path appends under this lock and
    /// wakes nobody.
    pending: std::sync::Mutex<Vec<Entry>>,
    done: std::sync::atomic::AtomicBool,
    thread: std::sync::Mutex<Option<JoinHandle<()>>>,
}

static LOG: OnceLock<Option<Log>> = OnceLock::new();

fn failed(path: &Path, reason: String) -> NetError {
    NetError::FlightLog {
        path: path.display().to_string(),
        reason,
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Arms the flight recorder from [`ENV`], once, at a node's start ([`crate::run_node`]).
pub fn install() -> Result<()> {
    let Some(dir) = std::env::var_os(ENV).map(PathBuf::from) else {
        let _ = LOG.set(None);
        return Ok(());
    };
    let (path, w) = create(&dir)?;
    let log = Log {
        pending: std::sync::Mutex::new(Vec::with_capacity(1024)),
        done: std::sync::atomic::AtomicBool::new(false),
        thread: std::sync::Mutex::new(None),
    };
    // Armed already (a second call): that log stands.
    let Ok(()) = LOG.set(Some(log)) else {
        return Ok(());
    };
    let Some(Some(log)) = LOG.get() else {
        return Ok(());
    };
    let t = std::thread::Builder::new()
        .name("flight-log".into())
        .spawn(move || writer(log, w))
        .map_err(|e| failed(&path, format!("cannot start its thread: {e}")))?;
    if let Ok(mut slot) = log.thread.lock() {
        *slot = Some(t);
    }
    Ok(())
}

fn create(dir: &Path) -> Result<(PathBuf, BufWriter<std::fs::File>)> {
    let program = std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "process".into());
    let path = dir.join(format!("{program}-{}.flight", std::process::id()));
    let file = std::fs::File::create(&path)
        .map_err(|e| failed(&path, format!("cannot create it ({ENV}): {e}")))?;
    let mut w = BufWriter::with_capacity(1 << 16, file);
    w.write_all(MAGIC)
        .and_then(|_| w.flush())
        .map_err(|e| failed(&path, format!("cannot write it: {e}")))?;
    Ok((path, w))
}

/// The writer thread, at the lowest priority: every [`FLUSH_EVERY`] it takes what was logged
/// and writes it out (a thread woken per message would cost the loop a context switch each
/// time); a write error ends the log (the process goes on).
fn writer(log: &Log, mut w: BufWriter<std::fs::File>) {
    // SAFETY: nice(2) changes this thread's priority only (Linux threads have their own).
    unsafe {
        libc::nice(19);
    }
    let mut batch = Vec::with_capacity(1024);
    loop {
        let last = log.done.load(std::sync::atomic::Ordering::SeqCst);
        if !last {
            std::thread::park_timeout(FLUSH_EVERY);
        }
        if let Ok(mut p) = log.pending.lock() {
            std::mem::swap(&mut *p, &mut batch);
        }
        for e in batch.drain(..) {
            if encode(&mut w, &e).is_err() {
                return;
            }
        }
        if w.flush().is_err() || last {
            return;
        }
    }
}

/// A whole flight log's bytes: [`MAGIC`] and `entries` (what the writer thread puts in a file;
/// for tools and tests).
pub fn encode_log(entries: &[Entry]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    for e in entries {
        // Writing to a Vec cannot fail.
        let _ = encode(&mut out, e);
    }
    out
}

fn encode(w: &mut impl Write, e: &Entry) -> std::io::Result<()> {
    w.write_all(&[e.direction as u8])?;
    w.write_all(&e.time_ns.to_le_bytes())?;
    w.write_all(&(e.key.len() as u32).to_le_bytes())?;
    w.write_all(e.key.as_bytes())?;
    w.write_all(&(e.payload.len() as u32).to_le_bytes())?;
    w.write_all(&e.payload)
}

fn log(direction: Direction, key: &str, payload: &[u8]) {
    let Some(Some(log)) = LOG.get() else {
        return;
    };
    let payload = if payload.len() > MAX_LOGGED_PAYLOAD {
        Vec::new()
    } else {
        payload.to_vec()
    };
    let e = Entry {
        direction,
        time_ns: now_ns(),
        key: key.to_string(),
        payload,
    };
    if let Ok(mut p) = log.pending.lock() {
        p.push(e);
    }
}

/// The flight recorder is armed in this process.
pub fn armed() -> bool {
    matches!(LOG.get(), Some(Some(_)))
}

/// Logs a message this process publishes on `key`, now.
pub fn published(key: &str, payload: &[u8]) {
    log(Direction::Published, key, payload);
}

/// Logs a message this process received on `key`, now.
pub fn received(key: &str, payload: &[u8]) {
    log(Direction::Received, key, payload);
}

/// Writes out what is logged and closes the log (a node's normal exit; [`crate::run_node`]
/// calls it).
pub fn finish() {
    let Some(Some(log)) = LOG.get() else {
        return;
    };
    log.done.store(true, std::sync::atomic::Ordering::SeqCst);
    if let Ok(mut t) = log.thread.lock()
        && let Some(t) = t.take()
    {
        t.thread().unpark();
        let _ = t.join();
    }
}

/// Reads a flight log: every whole record, in order. A torn last record (the process was
/// killed while writing it) ends the log without an error.
pub fn read(path: &Path) -> Result<Vec<Entry>> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| failed(path, format!("cannot read it: {e}")))?;
    decode(&bytes).map_err(|why| failed(path, why))
}

/// Decodes a flight log's bytes ([`read`]).
pub fn decode(bytes: &[u8]) -> std::result::Result<Vec<Entry>, String> {
    let body = bytes
        .strip_prefix(MAGIC.as_slice())
        .ok_or("not a flight log (no CDPRFLT1 magic)")?;
    let mut out = Vec::new();
    let mut r = body;
    let take = |r: &mut &[u8], n: usize| -> Option<Vec<u8>> {
        (r.len() >= n).then(|| {
            let (a, b) = r.split_at(n);
            *r = b;
            a.to_vec()
        })
    };
    loop {
        if r.is_empty() {
            return Ok(out);
        }
        let rec = (|| {
            let d = take(&mut r, 1)?[0];
            let t = u64::from_le_bytes(take(&mut r, 8)?.try_into().ok()?);
            let kl = u32::from_le_bytes(take(&mut r, 4)?.try_into().ok()?) as usize;
            let key = String::from_utf8(take(&mut r, kl)?).ok()?;
            let pl = u32::from_le_bytes(take(&mut r, 4)?.try_into().ok()?) as usize;
            let payload = take(&mut r, pl)?;
            let direction = match d {
                0 => Direction::Published,
                1 => Direction::Received,
                _ => return None,
            };
            Some(Entry {
                direction,
                time_ns: t,
                key,
                payload,
            })
        })();
        match rec {
            Some(e) => out.push(e),
            // Torn (or garbled) from here on: what came before stands.
            None => return Ok(out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(d: Direction, t: u64, key: &str, p: &str) -> Entry {
        Entry {
            direction: d,
            time_ns: t,
            key: key.into(),
            payload: p.as_bytes().to_vec(),
        }
    }

    #[test]
    fn records_round_trip_and_a_torn_tail_is_cut() {
        let es = [
            entry(Direction::Published, 1, "cdpr/x/state", "{\"seq\":1}"),
            entry(Direction::Received, 2, "cdpr/x/base/1/cmd", "{}"),
            entry(Direction::Published, u64::MAX, "k", ""),
        ];
        let mut bytes = MAGIC.to_vec();
        for e in &es {
            encode(&mut bytes, e).unwrap();
        }
        assert_eq!(decode(&bytes).unwrap(), es);
        for cut in 1..20 {
            let torn = &bytes[..bytes.len() - cut];
            let got = decode(torn).unwrap();
            assert!(got.len() < es.len() || cut == 0);
            assert_eq!(got[..], es[..got.len()]);
        }
        assert!(decode(b"garbage").is_err());
        assert_eq!(decode(MAGIC).unwrap(), vec![]);
    }
}
