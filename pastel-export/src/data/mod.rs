//! The data the models learn from, and the expert that makes it: the scenario file, any spec
//! compiled to a mixed-integer program, verified expert trajectories and recoveries, and the
//! dataset. Nothing here needs burn or tract.
//!
//! The modules build on each other in one direction: [`dynamics`] (the robot and its signal)
//! ← [`micp`] (STL → MILP) ← [`scenario`] (the file, which checks each spec is satisfiable)
//! ← [`qp`] and [`expert`] (solve, smooth, verify) ← [`dataset`]; [`families`] draws tasks
//! (boxes and a spec over them) for scenarios with random layouts.

pub mod dataset;
pub mod dynamics;
pub mod expert;
pub mod families;
pub mod micp;
pub mod qp;
pub mod scenario;
