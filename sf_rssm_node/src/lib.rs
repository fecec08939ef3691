//! sf-rssm: the ROS 2 node that drives a car with a policy in lockstep with the simulator bridge.
//!
//! `node` holds the ROS 2 runtime (topics, step assembly, watchdog, diagnostics, echo); `policy` the
//! decision makers that turn one assembled step into an action; `vehicle` the mapping from the normalised
//! action to the contract's drive command.

pub mod campaign;
pub mod config;
pub mod data;
pub mod model;
pub mod node;
pub mod observation;
pub mod policy;
pub mod train;
pub mod vehicle;
