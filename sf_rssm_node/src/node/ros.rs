//! Context, node and typed topic creation on ros2-client, honouring `ROS_DOMAIN_ID`.
use std::net::{IpAddr, Ipv4Addr};
use std::time::Duration;

use anyhow::{Context as _, Result, anyhow, bail};
use msgs::RosMessage;
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::dds::rustdds::mio1::{Events, Poll};
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, Subscription,
};

/// The domain from `ROS_DOMAIN_ID` (0 when unset). ros2-client's `Context::new()` ignores the variable.
pub fn domain_id() -> Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => match s.trim().parse::<u16>() {
            Ok(id) if id <= 232 => Ok(id),
            _ => bail!("ROS_DOMAIN_ID={s:?} is not a domain id (an integer from 0 to 232)"),
        },
    }
}

/// True when the user limited ROS 2 to this host, the way rclcpp and rclpy read it: Kilted's
/// `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` or the older `ROS_LOCALHOST_ONLY=1`.
pub fn localhost_only() -> bool {
    let range = std::env::var("ROS_AUTOMATIC_DISCOVERY_RANGE").unwrap_or_default();
    let legacy = std::env::var("ROS_LOCALHOST_ONLY").unwrap_or_default();
    range.trim().eq_ignore_ascii_case("localhost") || legacy.trim() == "1"
}

/// Waits for events like `Poll::poll`, except that a signal interrupting the wait is not an error.
pub fn poll_events(poll: &mut Poll, events: &mut Events, timeout: Duration) -> std::io::Result<()> {
    match poll.poll(events, Some(timeout)) {
        Err(e) if e.kind() != std::io::ErrorKind::Interrupted => Err(e),
        _ => Ok(()),
    }
}

pub fn create_node(name: &str) -> Result<Node> {
    let domain = domain_id()?;
    let context = if localhost_only() {
        // Advertising only the loopback locator also saves Fast DDS peers one send per sample per interface.
        let participant = DomainParticipantBuilder::new(domain)
            .with_only_networks([IpAddr::from(Ipv4Addr::LOCALHOST)])
            .build()
            .map_err(|e| anyhow!("cannot start DDS on domain {domain} (localhost only): {e}"))?;
        Context::from_domain_participant(participant)
    } else {
        Context::with_options(ContextOptions::new().domain_id(domain))
    }
    .map_err(|e| anyhow!("cannot start DDS on domain {domain}: {e}"))?;
    context
        .new_node(NodeName::new("/", name).context("node name")?, NodeOptions::new().enable_rosout(false))
        .map_err(|e| anyhow!("cannot create node {name}: {e:?}"))
}

/// `/a/b/c` -> namespace `/a/b`, base `c`.
fn ros_name(topic: &str) -> Result<Name> {
    let (namespace, base) = topic.rsplit_once('/').ok_or_else(|| anyhow!("topic {topic:?} must start with /"))?;
    let namespace = if namespace.is_empty() { "/" } else { namespace };
    Name::new(namespace, base).map_err(|e| anyhow!("topic {topic:?} is not a valid ROS name: {e:?}"))
}

pub fn subscribe<M: RosMessage + 'static>(node: &mut Node, topic: &str, qos: &QosProfile) -> Result<Subscription<M>> {
    let t = node
        .create_topic(&ros_name(topic)?, MessageTypeName::new(M::package(), M::type_base()), qos)
        .map_err(|e| anyhow!("topic {topic}: {e}"))?;
    node.create_subscription::<M>(&t, None).map_err(|e| anyhow!("subscribing {topic}: {e}"))
}

pub fn advertise<M: RosMessage>(node: &mut Node, topic: &str, qos: &QosProfile) -> Result<Publisher<M>> {
    let t = node
        .create_topic(&ros_name(topic)?, MessageTypeName::new(M::package(), M::type_base()), qos)
        .map_err(|e| anyhow!("topic {topic}: {e}"))?;
    node.create_publisher::<M>(&t, None).map_err(|e| anyhow!("advertising {topic}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_split_at_the_last_slash() {
        assert_eq!(format!("{:?}", ros_name("/clock").unwrap()), format!("{:?}", Name::new("/", "clock").unwrap()));
        assert!(ros_name("/ego/camera/image_raw").is_ok());
        assert!(ros_name("no_slash").is_err());
    }
}
