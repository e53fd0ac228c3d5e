//! The localhost launcher of the distributed system: the sim node, four base agents and the
//! coordinator as separate processes, in Zenoh peer mode with multicast scouting off and
//! explicit endpoints (each process listens on its own free port and connects to every one
//! started before it: a full mesh), under a unique key prefix; beside it, off the control path,
//! a router that links to every process and serves monitoring clients on one endpoint
//! ([`crate::router`]).
//!
//! The children run in their own process group, so a Ctrl-C at the terminal reaches only the
//! launcher, which then stops them in order: the bases first (they decelerate to rest), then
//! the coordinator and the sim, the router last. Children never outlive the launcher: dropping [`Fleet`] ends
//! whatever is left.

use std::net::TcpListener;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// Installs the launcher's SIGINT/SIGTERM handler (sets a flag the wait loop reads).
pub fn install_signal_handler() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// Whether Ctrl-C (or SIGTERM) arrived.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// One child process with its role.
pub struct Proc {
    /// `sim`, `coordinator`, `base-1` ...
    pub name: String,
    /// The process.
    pub child: Child,
}

/// Child processes by role. Dropping them stops them as [`Procs::shutdown`] does: children
/// never outlive their owner, also when it fails.
#[derive(Default)]
pub struct Procs(pub Vec<Proc>);

impl std::ops::Deref for Procs {
    type Target = Vec<Proc>;
    fn deref(&self) -> &Vec<Proc> {
        &self.0
    }
}

impl std::ops::DerefMut for Procs {
    fn deref_mut(&mut self) -> &mut Vec<Proc> {
        &mut self.0
    }
}

/// How the processes of a run are networked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Topology {
    /// Every process on the loopback in a full peer mesh (the control path), the monitor
    /// router beside it ([`crate::router`]).
    #[default]
    Mesh,
    /// The lab's: each agent in a network namespace of its own across a veth link, every
    /// process a client of a router in the lab namespace ([`crate::labnet`]; needs root).
    Lab,
}

/// The number of bases, hence of agents.
pub const NUM_BASES: usize = cdpr_proto::NUM_BASES;

/// The running processes of one CDPR.
pub struct Fleet {
    /// Every child, agents first (dropped before `lab`: the processes end before their
    /// namespaces go).
    pub procs: Procs,
    /// The namespaces of a lab topology run.
    pub lab: Option<crate::labnet::LabNet>,
    /// Where the sim writes its summary and trace.
    pub dir: PathBuf,
    /// The key prefix of this run.
    pub prefix: String,
    /// The sim's listening endpoint (a client that connects there sees the state and can add
    /// obstacles).
    pub sim_endpoint: String,
    /// Every process's listening endpoint (a recorder connects to them all: peers do not
    /// forward each other's messages).
    pub endpoints: Vec<String>,
    /// The router's endpoint: a client connected there sees every key and every message of
    /// the run ([`crate::router`]); `None` where no router was started.
    pub monitor_endpoint: Option<String>,
}

/// Niceness of the base agents on a shared machine. On the robots every agent has a computer
/// of its own; on localhost six processes share the cores, and each state wakes the coordinator
/// and the four agents at once (the agents only note its arrival). Ranking the agents below the
/// coordinator and the sim lets the coordinator compute first, as it would on the lab PC.
pub const AGENT_NICENESS: i32 = 5;

/// [`AGENT_NICENESS`], or `CDPR_AGENT_NICENESS` (0 turns it off; for comparisons).
pub fn agent_niceness() -> i32 {
    std::env::var("CDPR_AGENT_NICENESS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(AGENT_NICENESS)
}

/// Options of a distributed run.
pub struct Launch<'a> {
    /// Scenario file.
    pub scenario: &'a Path,
    /// `realtime` or `lockstep`.
    pub clock: cdpr_net::Clock,
    /// `ttc`, `apf` or `sac`.
    pub controller: &'a str,
    /// The policy file for `sac`.
    pub model: &'a Path,
    /// Ask the sim for a trace (for the plot).
    pub trace: bool,
    /// The coordinator's safety shield.
    pub shield: cdpr_net::Switch,
    /// The coordinator's stall recovery for `sac` (`cdpr_coordinator::recovery`).
    pub recovery: cdpr_net::Switch,
    /// Mutual TLS and access control with the certificates in this directory (`cdpr certs`);
    /// `None`: plain TCP.
    pub secure: Option<&'a Path>,
    /// The localhost mesh or the lab's topology.
    pub topology: Topology,
    /// A recorder joins the run: the sim starts it once the recorder hears every process
    /// (`--wait-for-recorder`), so that the recording holds it from its first state.
    pub recorded: bool,
    /// Every process keeps a flight log in this directory (`cdpr_net::flight`), merged into
    /// the run's recording after it (`crate::rec::FlightRecording`).
    pub flight_log: Option<&'a Path>,
}

impl<'a> Launch<'a> {
    /// A real-time run of `scenario` on the localhost mesh with `controller`, the committed
    /// policy's file, the shield on, plain TCP, no trace and no recorder: change the fields that
    /// differ (`Launch { clock: Clock::Lockstep, ..Launch::realtime(path, "ttc") }`).
    pub fn realtime(scenario: &'a Path, controller: &'a str) -> Self {
        Launch {
            scenario,
            clock: cdpr_net::Clock::Realtime,
            controller,
            model: Path::new(crate::learn::DEFAULT_MODEL),
            trace: false,
            shield: cdpr_net::Switch::On,
            recovery: cdpr_net::Switch::On,
            secure: None,
            topology: Topology::Mesh,
            recorded: false,
            flight_log: None,
        }
    }
}

/// A copy of `scenario` cut to its first `seconds`, written into `dir` as `name`; its path and
/// its TOML.
pub fn cut_scenario(
    scenario: &Path,
    seconds: f64,
    dir: &Path,
    name: &str,
) -> Result<(PathBuf, toml::Value)> {
    let text = std::fs::read_to_string(scenario)
        .with_context(|| format!("cannot read {}", scenario.display()))?;
    let mut value: toml::Value = toml::from_str(&text)?;
    value["duration_s"] = toml::Value::Float(seconds);
    std::fs::create_dir_all(dir)?;
    let short = dir.join(name);
    std::fs::write(&short, toml::to_string(&value)?)?;
    Ok((short, value))
}

/// `endpoint` on TLS where the run is secure (`tcp/HOST:PORT` becomes `tls/HOST:PORT`).
pub fn secured(endpoint: String, secure: bool) -> String {
    match endpoint.strip_prefix("tcp/") {
        Some(rest) if secure => format!("tls/{rest}"),
        _ => endpoint,
    }
}

/// Free TCP ports on the loopback, held until all are chosen.
pub fn free_ports(n: usize) -> Result<Vec<u16>> {
    Ok(reserve_ports(n)?.0)
}

/// [`free_ports`], each still bound by the listeners returned: until they drop, the kernel
/// hands none of these ports to another socket bound to port 0 (a fault proxy of
/// `cdpr chaos`, started after the ports are chosen).
pub fn reserve_ports(n: usize) -> Result<(Vec<u16>, Vec<TcpListener>)> {
    let listeners: Vec<TcpListener> = (0..n)
        .map(|_| TcpListener::bind("127.0.0.1:0"))
        .collect::<std::io::Result<_>>()
        .context("no free port on 127.0.0.1")?;
    let ports = listeners
        .iter()
        .map(|l| Ok(l.local_addr()?.port()))
        .collect::<Result<_>>()?;
    Ok((ports, listeners))
}

/// The Zenoh endpoint of a loopback port.
pub fn loopback(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// The network flags of process `k` in a full mesh on the loopback: listen on `ports[k]`,
/// connect to the processes before it (each pair is joined once, by the later one), under
/// `prefix`.
pub fn mesh_args(prefix: &str, ports: &[u16], k: usize) -> Vec<String> {
    let mut a = vec![
        "--prefix".to_string(),
        prefix.to_string(),
        "--listen".into(),
        loopback(ports[k]),
    ];
    for p in &ports[..k] {
        a.push("--connect".into());
        a.push(loopback(*p));
    }
    a
}

/// What every launched process gets: its own
/// process group (the terminal's Ctrl-C goes to the launcher only), gossip off (every pair has
/// its link in the arguments, `mesh_args`) and a scheduling niceness (`setpriority`, 0 =
/// unchanged).
fn prepare_child(c: &mut Command, nice: i32) {
    c.process_group(0);
    if std::env::var_os("CDPR_GOSSIP").is_none() {
        c.env("CDPR_GOSSIP", "false");
    }
    if nice != 0 {
        // SAFETY: setpriority is async-signal-safe and touches only the child.
        unsafe {
            c.pre_exec(move || {
                if libc::setpriority(libc::PRIO_PROCESS, 0, nice) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
}

/// The hidden first argument of `cdpr` that runs one of the node binaries inside it (`cdpr
/// exec-node cdpr-sim node ...`): an installed `cdpr` alone can launch the whole system.
pub const EXEC_NODE: &str = "exec-node";

/// The node binaries `cdpr` carries inside it.
pub const NODE_BINARIES: [&str; 3] = ["cdpr-sim", "cdpr-base-agent", "cdpr-coordinator"];

/// The path of one of the project's binaries: in `$CDPR_BIN_DIR` if set, else next to this
/// executable (or one folder up, for test executables in `target/*/deps`).
pub fn sibling(name: &str) -> Result<PathBuf> {
    find_sibling(name).with_context(|| {
        format!(
            "{name} not found next to {}: build the whole workspace (cargo build --release --workspace)",
            std::env::current_exe()
                .map(|e| e.display().to_string())
                .unwrap_or_default()
        )
    })
}

fn find_sibling(name: &str) -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?;
    let mut places: Vec<PathBuf> = Vec::new();
    if let Some(d) = std::env::var_os("CDPR_BIN_DIR") {
        places.push(PathBuf::from(d));
    }
    places.push(dir.to_path_buf());
    if let Some(up) = dir.parent() {
        places.push(up.to_path_buf());
    }
    places.iter().map(|d| d.join(name)).find(|p| p.exists())
}

/// The command that starts node binary `name` (one of [`NODE_BINARIES`]): the binary next to
/// this one where it is there (a workspace build), else this `cdpr` executable running it
/// inside ([`EXEC_NODE`]; `cargo install --path cli` installs `cdpr` alone).
pub fn node_command(name: &str) -> Result<Command> {
    if let Some(p) = find_sibling(name) {
        return Ok(Command::new(p));
    }
    let exe = std::env::current_exe()?;
    let is_cdpr = exe.file_name().is_some_and(|f| f == "cdpr");
    if !is_cdpr || !NODE_BINARIES.contains(&name) {
        return sibling(name).map(Command::new);
    }
    let mut c = Command::new(exe);
    c.args([EXEC_NODE, name]);
    Ok(c)
}

/// The six processes of a run, in the launcher's order: the agents, the coordinator, the sim.
pub const PROCESS_NAMES: [&str; 6] = ["base-1", "base-2", "base-3", "base-4", "coordinator", "sim"];

/// The command of process `k` of a run ([`PROCESS_NAMES`]`[k]`) with its network flags `net`,
/// the sim writing its summary, events and trace into `dir`; and its niceness.
pub fn process_command(
    opts: &Launch,
    k: usize,
    net: &[String],
    dir: &Path,
) -> Result<(Command, i32)> {
    let net: Vec<String> = net
        .iter()
        .map(|a| secured(a.clone(), opts.secure.is_some()))
        .collect();
    let (mut c, nice) = unsecured_command(opts, k, &net, dir)?;
    if k != 5 {
        // The launcher's stdout carries its JSON (a summary, the bench's figures): what a node
        // writes there (Zenoh logs to stdout) goes to stderr. The sim's is set apart already.
        c.stdout(std::io::stderr());
    }
    if let Some(certs) = opts.secure {
        for (var, value) in crate::certs::env(certs, PROCESS_NAMES[k]) {
            c.env(var, value);
        }
    }
    if let Some(d) = opts.flight_log {
        c.env(cdpr_net::flight::ENV, d);
    }
    Ok((c, nice))
}

fn unsecured_command(
    opts: &Launch,
    k: usize,
    net: &[String],
    dir: &Path,
) -> Result<(Command, i32)> {
    match k {
        0..=3 => {
            let mut c = node_command("cdpr-base-agent")?;
            c.args(["--id", &(k + 1).to_string(), "--clock", opts.clock.as_str()]);
            c.args(net);
            Ok((c, agent_niceness()))
        }
        4 => {
            let mut c = node_command("cdpr-coordinator")?;
            c.arg(opts.scenario);
            c.args([
                "--controller",
                opts.controller,
                "--clock",
                opts.clock.as_str(),
                "--shield",
                opts.shield.as_str(),
                "--recovery",
                opts.recovery.as_str(),
            ]);
            c.arg("--model").arg(opts.model);
            c.args(net);
            Ok((c, 0))
        }
        5 => {
            let mut c = node_command("cdpr-sim")?;
            c.arg("node").arg(opts.scenario);
            c.args([
                "--clock",
                opts.clock.as_str(),
                "--controller",
                opts.controller,
            ]);
            c.arg("--summary").arg(dir.join("summary.json"));
            c.arg("--events").arg(dir.join("events.jsonl"));
            if opts.trace {
                c.arg("--trace").arg(dir.join("trace.json"));
            }
            if opts.recorded {
                c.arg("--wait-for-recorder");
            }
            c.args(net);
            c.stdout(std::process::Stdio::null());
            Ok((c, 0))
        }
        _ => bail!("no process {k}: a run has {}", PROCESS_NAMES.len()),
    }
}

/// The command of a run's router (`cdpr router`, [`crate::router`]): it listens on `listen`
/// and links to every process's endpoint in `mesh`; on a secure run with the `router`
/// certificate.
pub fn router_command(
    prefix: &str,
    listen: &[String],
    mesh: &[String],
    secure: Option<&Path>,
) -> Result<Command> {
    let exe = std::env::current_exe()?;
    let mut c = if exe.file_name().is_some_and(|f| f == "cdpr") {
        Command::new(exe)
    } else {
        Command::new(sibling("cdpr")?)
    };
    c.args(["router", "--quiet", "--prefix", prefix]);
    // Zenoh logs to stdout; the launcher's stdout carries its JSON.
    c.stdout(std::io::stderr());
    for e in listen {
        c.args(["--listen", e]);
    }
    for e in mesh {
        c.args(["--connect", e]);
    }
    if let Some(certs) = secure {
        for (var, value) in crate::certs::env(certs, "router") {
            c.env(var, value);
        }
    }
    Ok(c)
}

/// A unique key prefix and a fresh directory for one run's files.
pub fn run_prefix_and_dir(kind: &str) -> Result<(String, PathBuf)> {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .subsec_nanos();
    let prefix = format!("cdpr/{kind}-{}-{nanos}", std::process::id());
    let dir = std::env::temp_dir().join(format!("cdpr-{kind}-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok((prefix, dir))
}

impl Fleet {
    /// Starts the six processes.
    pub fn start(opts: &Launch) -> Result<Self> {
        Ok(Self::start_with(opts, |_, _| Ok(()))?.0)
    }

    /// Starts the six processes, after `before(prefix, endpoints)` (a recorder that must hear
    /// the run from its first state joins before the processes exist: it connects as they come
    /// up).
    pub fn start_with<T>(
        opts: &Launch,
        before: impl FnOnce(&str, &[String]) -> Result<T>,
    ) -> Result<(Self, T)> {
        if opts.topology == Topology::Lab {
            return Self::start_lab(opts, before);
        }
        let ports = free_ports(PROCESS_NAMES.len() + 1)?;
        let (router_port, ports) = ports.split_last().context("no ports")?;
        let (prefix, dir) = run_prefix_and_dir("run")?;
        let secure = opts.secure.is_some();
        let mut fleet = Fleet {
            procs: Procs::default(),
            lab: None,
            dir: dir.clone(),
            prefix: prefix.clone(),
            sim_endpoint: secured(loopback(ports[5]), secure),
            endpoints: ports
                .iter()
                .map(|p| secured(loopback(*p), secure))
                .collect(),
            monitor_endpoint: Some(secured(loopback(*router_port), secure)),
        };
        // The monitor router first: it links to each process as that one comes up.
        let router = router_command(
            &prefix,
            &[secured(loopback(*router_port), secure)],
            &fleet.endpoints,
            opts.secure,
        )?;
        fleet.procs.spawn("router".into(), router, 0)?;
        let t = before(&fleet.prefix, &fleet.endpoints)?;
        for (k, name) in PROCESS_NAMES.iter().enumerate() {
            let (c, nice) = process_command(opts, k, &mesh_args(&prefix, ports, k), &dir)?;
            fleet.procs.spawn(name.to_string(), c, nice)?;
        }
        Ok((fleet, t))
    }

    /// [`Fleet::start_with`] in the lab topology: the namespaces, the router in the lab's,
    /// then every process as its client.
    fn start_lab<T>(
        opts: &Launch,
        before: impl FnOnce(&str, &[String]) -> Result<T>,
    ) -> Result<(Self, T)> {
        use crate::labnet::LabNet;
        let lab = LabNet::create()?;
        let (prefix, dir) = run_prefix_and_dir("lab")?;
        let secure = opts.secure.is_some();
        let at_lab = secured(lab.lab_router_endpoint(), secure);
        let mut fleet = Fleet {
            procs: Procs::default(),
            dir: dir.clone(),
            prefix: prefix.clone(),
            sim_endpoint: at_lab.clone(),
            endpoints: vec![at_lab.clone()],
            monitor_endpoint: Some(at_lab),
            lab: None,
        };
        let listen: Vec<String> = lab
            .router_listen()
            .into_iter()
            .map(|e| secured(e, secure))
            .collect();
        let mut router = router_command(&prefix, &listen, &[], opts.secure)?;
        lab.in_lab(&mut router);
        fleet.procs.spawn("router".into(), router, 0)?;
        let t = before(&fleet.prefix, &fleet.endpoints)?;
        for (k, name) in PROCESS_NAMES.iter().enumerate() {
            let robot = (k < NUM_BASES).then_some(k + 1);
            let router = match robot {
                Some(n) => lab.robot_router_endpoint(n),
                None => lab.lab_router_endpoint(),
            };
            let net = ["--prefix", &prefix, "--connect", &router].map(String::from);
            let (mut c, nice) = process_command(opts, k, &net, &dir)?;
            c.env("CDPR_MODE", "client");
            match robot {
                Some(n) => lab.in_robot(&mut c, n),
                None => lab.in_lab(&mut c),
            }
            fleet.procs.spawn(name.to_string(), c, nice)?;
        }
        fleet.lab = Some(lab);
        Ok((fleet, t))
    }

    /// Waits for the sim to finish the scenario, watching for Ctrl-C and for a child dying.
    pub fn wait_for_sim(&mut self) -> Result<ExitStatus> {
        loop {
            if interrupted() {
                self.shutdown();
                bail!("interrupted: every process stopped, bases first");
            }
            for p in self.procs.iter_mut() {
                if let Some(status) = p.child.try_wait()? {
                    if p.name == "sim" {
                        return Ok(status);
                    }
                    if !status.success() {
                        let name = p.name.clone();
                        self.shutdown();
                        bail!("{name} exited with {status} before the run ended");
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops every child, bases first ([`Procs::shutdown`]).
    pub fn shutdown(&mut self) {
        self.procs.shutdown();
    }
}

impl Procs {
    /// Spawns `name` (`base-N`, `coordinator`, `sim` or `router`: the order
    /// [`Procs::shutdown`] stops them in) with a scheduling niceness (`setpriority`, 0 = unchanged).
    pub fn spawn(&mut self, name: String, mut c: Command, nice: i32) -> Result<()> {
        prepare_child(&mut c, nice);
        let child = c.spawn().with_context(|| format!("cannot start {name}"))?;
        self.push(Proc { name, child });
        Ok(())
    }

    /// Stops every child: SIGINT to the agents (they brake to rest and exit), then to the
    /// coordinator and the sim, then to the router; whatever is still running after a grace period is killed.
    pub fn shutdown(&mut self) {
        let groups: [&[&str]; 3] = [
            &["base-1", "base-2", "base-3", "base-4"],
            &["coordinator", "sim"],
            &["router"],
        ];
        for group in groups {
            for p in self.iter_mut().filter(|p| group.contains(&p.name.as_str())) {
                if p.child.try_wait().ok().flatten().is_none() {
                    signal(&p.child, libc::SIGINT);
                }
            }
            let deadline = Instant::now() + Duration::from_secs(3);
            while Instant::now() < deadline
                && self
                    .iter_mut()
                    .filter(|p| group.contains(&p.name.as_str()))
                    .any(|p| p.child.try_wait().ok().flatten().is_none())
            {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        for p in self.iter_mut() {
            if p.child.try_wait().ok().flatten().is_none() {
                let _ = p.child.kill();
                let _ = p.child.wait();
            }
        }
    }
}

/// Sends a signal to a child.
pub fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: kill(2) on the pid of a child we own and have not reaped.
    unsafe {
        libc::kill(child.id() as libc::pid_t, sig);
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        self.shutdown();
    }
}
