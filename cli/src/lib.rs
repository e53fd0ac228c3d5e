//! The `cdpr` command line's library: the localhost launcher of the distributed system and the
//! Fig. 8 plot, the training commands and the benchmarks, so that tests drive the same code as
//! the binary.

pub mod bench;
pub mod certs;
pub mod chaos;
pub mod labnet;
pub mod launch;
pub mod learn;
pub mod load;
pub mod netbench;
pub mod plot;
pub mod rec;
pub mod router;
