//! The ROS 2 runtime of the node: contract topics, step assembly, watchdog, diagnostics, `drive` and `echo`.
pub mod assembler;
pub mod diagnostics;
pub mod drive;
pub mod echo;
pub mod recorder;
pub mod ros;
pub mod topics;
pub mod watchdog;
