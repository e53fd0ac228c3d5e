//! `cdpr-sim`: the simulator's command line (see the library, `cdpr_sim_cli`).

fn main() -> anyhow::Result<()> {
    cdpr_sim_cli::main_from(std::env::args_os())
}
