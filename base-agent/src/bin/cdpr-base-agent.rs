//! `cdpr-base-agent`: one per robot, onboard (see `cdpr_base_agent::node`).

fn main() -> anyhow::Result<()> {
    cdpr_base_agent::node::main_from(std::env::args_os())
}
