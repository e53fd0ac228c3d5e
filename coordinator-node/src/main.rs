//! `cdpr-coordinator`: the coordinator on Zenoh (see the library, `cdpr_coordinator_node`).

fn main() -> anyhow::Result<()> {
    cdpr_coordinator_node::main_from(std::env::args_os())
}
