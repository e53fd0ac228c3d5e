//! The `cdpr` command line's library: the localhost launcher of the distributed system and the
//! Fig. 8 plot, so that tests drive the same code as the binary.
#![warn(missing_docs)]

pub mod launch;
pub mod learn;
pub mod netbench;
pub mod plot;
