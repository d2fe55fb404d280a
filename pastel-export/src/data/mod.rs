//! The data the models learn from, and the expert that makes it: the scenario file, any spec
//! compiled to a mixed-integer program, verified expert trajectories and recoveries, and the
//! dataset. Nothing here needs burn or tract. [`file`] reads a user's file with a ceiling on
//! its size, for each of them.
//!
//! The modules build on each other in one direction: [`dynamics`] (the robot and its signal)
//! ← [`layout`] (boxes, fixed or drawn) ← [`families`] (tasks: boxes and a spec over them)
//! ← [`micp`] (STL → MILP) ← [`scenario`] (the file, which checks each spec is satisfiable)
//! ← [`qp`] and [`expert`] (solve, smooth, verify) ← [`dataset`].

pub mod dataset;
pub mod dynamics;
pub mod expert;
pub mod families;
pub mod file;
pub mod layout;
pub mod micp;
pub mod qp;
pub mod scenario;
