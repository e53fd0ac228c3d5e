//! The lab topology on one machine (`cdpr run --distributed --topology lab`): each robot's
//! agent in a network namespace of its own, joined to the lab's namespace by a veth pair (its
//! wireless link); the router, the coordinator and the sim (standing in for the motion capture)
//! in the lab namespace; every process a client of the router, as README's lab deployment has
//! it. A partition is a real one: the robot's veth set down ([`LabNet::set_robot_link`]).
//!
//! ```text
//!   robot-1 ns            lab ns                                   robot-4 ns
//!   base-1 --10.77.1.2 === 10.77.1.1  router  10.77.4.1 === 10.77.4.2-- base-4
//!                          coordinator, sim on 127.0.0.1 (clients of the router)
//! ```
//!
//! Needs root (`ip netns`, veth: FACTS.md). The namespaces are named after the launcher's pid
//! and a counter, and are deleted when the [`LabNet`] is dropped, also when a test fails; the
//! veth pairs go with them.

use std::fs::File;
use std::os::fd::AsRawFd;
use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, anyhow, bail};

use crate::launch::NUM_BASES;

/// The router's port in the lab namespace.
pub const ROUTER_PORT: u16 = 7447;

static NEXT: AtomicUsize = AtomicUsize::new(0);

/// One namespace: its name and an open handle (a child joins it with `setns`).
struct Ns {
    name: String,
    handle: File,
}

/// The namespaces of one lab topology; deleted on drop.
pub struct LabNet {
    lab: Ns,
    robots: Vec<Ns>,
}

/// Runs `ip ARGS`, failing with its message.
fn ip(args: &[&str]) -> Result<()> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .context("cannot run `ip` (iproute2): the lab topology needs it")?;
    if !out.status.success() {
        bail!(
            "ip {}: {} (the lab topology needs root and network namespaces)",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

/// The router's address on each robot's link (robot N's at index N - 1).
pub fn router_ips() -> Vec<std::net::IpAddr> {
    (1..=NUM_BASES)
        .map(|n| std::net::IpAddr::from([10, 77, n as u8, 1]))
        .collect()
}

/// The robot side's and the lab side's interface of robot `n`'s link (each in its own
/// namespace, so the names need not be unique on the machine).
fn link_names(n: usize) -> (String, String) {
    (format!("wlan{n}"), format!("robot{n}"))
}

impl LabNet {
    /// Creates the lab namespace and one per robot, each robot joined to the lab by a veth
    /// pair on `10.77.N.0/24` (the lab side `.1`, the robot `.2`).
    pub fn create() -> Result<Self> {
        let tag = format!(
            "cdpr-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::SeqCst)
        );
        let mut names = vec![format!("{tag}-lab")];
        names.extend((1..=NUM_BASES).map(|n| format!("{tag}-robot{n}")));
        let mut made: Vec<Ns> = Vec::new();
        // Whatever fails half way, the namespaces made so far are deleted.
        let result = (|| -> Result<()> {
            for name in &names {
                ip(&["netns", "add", name])?;
                let handle = File::open(format!("/run/netns/{name}"))
                    .with_context(|| format!("cannot open namespace {name}"))?;
                made.push(Ns {
                    name: name.clone(),
                    handle,
                });
                ip(&["-n", name, "link", "set", "lo", "up"])?;
            }
            let lab = &names[0];
            for n in 1..=NUM_BASES {
                let robot = &names[n];
                let (r, l) = link_names(n);
                ip(&[
                    "link", "add", &r, "netns", robot, "type", "veth", "peer", "name", &l, "netns",
                    lab,
                ])?;
                ip(&[
                    "-n",
                    robot,
                    "addr",
                    "add",
                    &format!("10.77.{n}.2/24"),
                    "dev",
                    &r,
                ])?;
                ip(&[
                    "-n",
                    lab,
                    "addr",
                    "add",
                    &format!("10.77.{n}.1/24"),
                    "dev",
                    &l,
                ])?;
                ip(&["-n", robot, "link", "set", &r, "up"])?;
                ip(&["-n", lab, "link", "set", &l, "up"])?;
            }
            Ok(())
        })();
        let mut it = made.into_iter();
        let Some(lab) = it.next() else {
            return Err(result
                .err()
                .unwrap_or_else(|| anyhow!("no namespace was made")));
        };
        let net = LabNet {
            lab,
            robots: it.collect(),
        };
        // On an error `net` is dropped here, deleting what was made.
        result.map(|_| net)
    }

    /// The lab namespace's name (`ip netns exec NAME ...` reaches the router there).
    pub fn lab_name(&self) -> &str {
        &self.lab.name
    }

    /// Where the router listens: the loopback of the lab namespace and the lab side of every
    /// robot's link.
    pub fn router_listen(&self) -> Vec<String> {
        let mut l = vec![format!("tcp/127.0.0.1:{ROUTER_PORT}")];
        l.extend((1..=NUM_BASES).map(|n| format!("tcp/10.77.{n}.1:{ROUTER_PORT}")));
        l
    }

    /// The router's endpoint for a process in the lab namespace.
    pub fn lab_router_endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{ROUTER_PORT}")
    }

    /// The router's endpoint for robot `n` (1-based), across its link.
    pub fn robot_router_endpoint(&self, n: usize) -> String {
        format!("tcp/{}:{ROUTER_PORT}", router_ips()[n - 1])
    }

    /// Makes `c` start in the lab namespace.
    pub fn in_lab(&self, c: &mut Command) {
        enter(c, &self.lab.handle);
    }

    /// Makes `c` start in robot `n`'s namespace (1-based).
    pub fn in_robot(&self, c: &mut Command, n: usize) {
        enter(c, &self.robots[n - 1].handle);
    }

    /// Sets robot `n`'s link (1-based) down or up on the lab side: a real partition, the
    /// robot's sockets see their peer vanish.
    pub fn set_robot_link(&self, n: usize, up: bool) -> Result<()> {
        let (_, l) = link_names(n);
        ip(&[
            "-n",
            &self.lab.name,
            "link",
            "set",
            &l,
            if up { "up" } else { "down" },
        ])
    }
}

/// A child started by `c` joins the namespace `ns` before it runs (`setns` between fork and
/// exec; the handle is open for as long as the [`LabNet`]).
fn enter(c: &mut Command, ns: &File) {
    let fd = ns.as_raw_fd();
    // SAFETY: setns(2) is async-signal-safe and changes only the child's network namespace;
    // the descriptor stays open in the parent until the child has been spawned.
    unsafe {
        c.pre_exec(move || {
            if libc::setns(fd, libc::CLONE_NEWNET) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

impl Drop for LabNet {
    fn drop(&mut self) {
        for ns in std::iter::once(&self.lab).chain(&self.robots) {
            if let Err(e) = ip(&["netns", "del", &ns.name]) {
                eprintln!("warning: {e}");
            }
        }
    }
}
