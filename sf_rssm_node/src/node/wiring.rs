//! The drive loop's DDS side: its subscriptions, registered with one poll, its publishers, and draining what
//! arrived without letting one flooded topic starve the rest.
use std::time::{Duration, SystemTime};

use anyhow::{Context as _, Result};
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Float32;
use ros2_client::dds::rustdds::mio1::{Interest, Poll, Token};
use ros2_client::{MessageInfo, Publisher, Subscription};

use super::diagnostics::NodeStats;
use super::ros;
use super::topics::{CONTRACT_QOS, LISTEN_ANY_QOS, Topics};
use crate::observation::Reject;

const CLOCK: Token = Token(0);
const CAMERA: Token = Token(1);
const ODOMETRY: Token = Token(2);
const STATUS: Token = Token(3);
/// Upper bound of messages taken from one subscription per wake, so one flooded topic cannot starve the rest.
const MAX_TAKES_PER_WAKE: usize = 256;

pub struct Inputs {
    pub clock: Subscription<Clock>,
    pub camera: Subscription<Image>,
    pub odometry: Subscription<Odometry>,
    pub status: Subscription<DiagnosticArray>,
}

pub struct Outputs {
    pub cmd_vel: Publisher<TwistStamped>,
    pub action: Publisher<Joy>,
    pub diagnostics: Publisher<DiagnosticArray>,
    pub curiosity: Publisher<Float32>,
    pub prediction: Publisher<Image>,
}

/// The node's DDS side: its subscriptions, registered with one poll, and its publishers.
pub fn wire(topics: &Topics) -> Result<(ros2_client::Node, Inputs, Outputs, Poll)> {
    let mut node = ros::create_node("sf_rssm")?;
    let mut inputs = Inputs {
        clock: ros::subscribe(&mut node, &topics.clock, &LISTEN_ANY_QOS)?,
        camera: ros::subscribe(&mut node, &topics.camera, &CONTRACT_QOS)?,
        odometry: ros::subscribe(&mut node, &topics.odometry, &CONTRACT_QOS)?,
        status: ros::subscribe(&mut node, &topics.sim_status, &CONTRACT_QOS)?,
    };
    let outputs = Outputs {
        cmd_vel: ros::advertise(&mut node, &topics.cmd_vel, &CONTRACT_QOS)?,
        action: ros::advertise(&mut node, &topics.action, &CONTRACT_QOS)?,
        diagnostics: ros::advertise(&mut node, &topics.diagnostics, &CONTRACT_QOS)?,
        curiosity: ros::advertise(&mut node, &topics.curiosity, &CONTRACT_QOS)?,
        prediction: ros::advertise(&mut node, &topics.prediction, &CONTRACT_QOS)?,
    };
    let poll = Poll::new().context("creating the poll")?;
    poll.registry().register(&mut inputs.clock, CLOCK, Interest::READABLE)?;
    poll.registry().register(&mut inputs.camera, CAMERA, Interest::READABLE)?;
    poll.registry().register(&mut inputs.odometry, ODOMETRY, Interest::READABLE)?;
    poll.registry().register(&mut inputs.status, STATUS, Interest::READABLE)?;
    Ok((node, inputs, outputs, poll))
}

/// Takes what has arrived, with its receive time; undecodable samples are counted and skipped.
pub fn take_all<M: serde::de::DeserializeOwned + 'static>(
    sub: &Subscription<M>,
    stats: &mut NodeStats,
) -> Vec<(M, SystemTime)> {
    let mut out = Vec::new();
    for _ in 0..MAX_TAKES_PER_WAKE {
        match sub.take() {
            Ok(Some((msg, info))) => out.push((msg, received_at(&info))),
            Ok(None) => break,
            Err(e) => {
                stats.reject(Reject::Undecodable);
                if stats.rejected[&Reject::Undecodable].is_power_of_two() {
                    eprintln!("[sf-rssm] undecodable sample: {e}");
                }
            }
        }
    }
    out
}

pub fn received_at(info: &MessageInfo) -> SystemTime {
    info.received_timestamp()
        .and_then(|t| u64::try_from(t.to_nanos()).ok())
        .map(|ns| SystemTime::UNIX_EPOCH + Duration::from_nanos(ns))
        .unwrap_or_else(SystemTime::now)
}
