//! sf-rssm: the ROS 2 node that drives a car with a policy in lockstep with the simulator bridge, records
//! rosbag2 MCAP, and trains the SF-RSSM world model and its actor-critic from those bags.
//!
//! `node` holds the ROS 2 runtime (topics, step assembly, watchdog, diagnostics, recorder, echo); `policy` the
//! decision makers that turn one assembled step into an action; `vehicle` the mapping from the normalised
//! action to the contract's drive command; `steps` the step assembly and episode rule that the node and the
//! dataset share; `data` the bags and the training steps read from them; `model` the
//! dual-branch world model and behaviour learning; `run` a training run's folder (config, checkpoints, progress)
//! that the trainer writes and the node and campaign read; `train` the trainer and evaluation; `launch` a node
//! and bridge started together; `campaign` the collect-train-evaluate loop over them; `evaluation` the scores
//! of policies across scenarios x conditions; `cli` the subcommands' arguments; `threads` how many intra-op
//! threads training takes.

pub mod campaign;
pub mod cli;
pub mod config;
pub mod data;
pub mod evaluation;
pub mod launch;
pub mod model;
pub mod node;
pub mod observation;
pub mod policy;
pub mod realtime;
pub mod run;
pub mod steps;
#[cfg(test)]
mod test_support;
pub mod threads;
pub mod train;
pub mod vehicle;
