//! The ROS 2 runtime of the node: contract topics, step assembly, watchdog, diagnostics, the outgoing messages,
//! the DDS wiring, `drive` (its control loop in `control_loop`) and `echo`, and the Foxglove viewer with its SDK's log.
pub mod assembler;
mod control_loop;
pub mod diagnostics;
pub mod drive;
pub mod echo;
pub mod foxglove;
pub mod offpath;
pub mod outgoing;
pub mod record;
pub mod recorder;
pub mod ros;
pub mod sdk_log;
pub mod topics;
pub mod watchdog;
pub mod wiring;
