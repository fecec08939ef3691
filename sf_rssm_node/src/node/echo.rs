//! `sf-rssm echo TOPIC`: prints each message of a contract topic as YAML, like `ros2 topic echo`
//! (which the pip wheels do not ship). Long arrays are cut to their first elements, as ros2's
//! `--truncate-length` does.
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use msgs::RosMessage;
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Float32;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use serde_json::Value;

use super::ros;
use super::topics::{LISTEN_ANY_QOS, Topics};

#[derive(Debug, Clone)]
pub struct EchoOptions {
    pub topic: String,
    pub role: String,
    pub namespace: String,
    /// Stop after this many messages; 0 echoes until interrupted.
    pub count: u64,
    /// Arrays longer than this print their first elements and a count of the rest.
    pub array_limit: usize,
    /// Give up with an error when nothing arrives for this long.
    pub timeout: Option<Duration>,
}

/// Echoes until `count` messages, a timeout or `stop`; returns the number printed.
pub fn echo(options: &EchoOptions, stop: &AtomicBool, out: &mut dyn Write) -> Result<u64> {
    let topics = Topics::in_namespace(&options.namespace, &options.role);
    let Some(spec) = topics.find(&options.topic) else {
        let known: Vec<String> = topics.all().iter().map(|t| format!("{} ({})", t.name, t.type_name)).collect();
        bail!("{} is not a contract topic; known topics: {}", options.topic, known.join(", "));
    };
    match spec.type_name {
        Clock::TYPE_NAME => echo_typed::<Clock>(options, stop, out),
        Image::TYPE_NAME => echo_typed::<Image>(options, stop, out),
        Odometry::TYPE_NAME => echo_typed::<Odometry>(options, stop, out),
        DiagnosticArray::TYPE_NAME => echo_typed::<DiagnosticArray>(options, stop, out),
        TwistStamped::TYPE_NAME => echo_typed::<TwistStamped>(options, stop, out),
        Joy::TYPE_NAME => echo_typed::<Joy>(options, stop, out),
        Float32::TYPE_NAME => echo_typed::<Float32>(options, stop, out),
        other => bail!("no echo for type {other}"),
    }
}

fn echo_typed<M: RosMessage + 'static>(options: &EchoOptions, stop: &AtomicBool, out: &mut dyn Write) -> Result<u64> {
    let mut node = ros::create_node("sf_rssm_echo")?;
    let mut sub = ros::subscribe::<M>(&mut node, &options.topic, &LISTEN_ANY_QOS)?;
    let mut poll = Poll::new()?;
    poll.registry().register(&mut sub, Token(0), Interest::READABLE)?;
    let mut events = Events::with_capacity(4);
    let mut printed = 0;
    let mut last_message = Instant::now();
    while !stop.load(Ordering::Relaxed) && (options.count == 0 || printed < options.count) {
        ros::poll_events(&mut poll, &mut events, Duration::from_millis(100)).context("polling")?;
        loop {
            match sub.take() {
                Ok(Some((msg, _))) => {
                    writeln!(out, "{}---", render(&msg, options.array_limit)?)?;
                    out.flush()?;
                    printed += 1;
                    last_message = Instant::now();
                    if options.count > 0 && printed >= options.count {
                        break;
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!("[sf-rssm echo] a sample on {} does not decode as {}: {e}", options.topic, M::TYPE_NAME)
                }
            }
        }
        if options.timeout.is_some_and(|limit| last_message.elapsed() > limit) {
            bail!("no message on {} for {:.1} s", options.topic, last_message.elapsed().as_secs_f64());
        }
    }
    Ok(printed)
}

/// The YAML text of one message with long arrays cut.
pub fn render<M: serde::Serialize>(msg: &M, array_limit: usize) -> Result<String> {
    let mut value = serde_json::to_value(msg)?;
    truncate_arrays(&mut value, array_limit);
    Ok(serde_yaml::to_string(&value)?)
}

fn truncate_arrays(value: &mut Value, limit: usize) {
    match value {
        Value::Array(items) => {
            if items.len() > limit {
                let rest = items.len() - limit;
                items.truncate(limit);
                items.push(Value::String(format!("... {rest} more")));
            }
            items.iter_mut().for_each(|v| truncate_arrays(v, limit));
        }
        Value::Object(fields) => fields.values_mut().for_each(|v| truncate_arrays(v, limit)),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::sensor_msgs::Image;

    #[test]
    fn renders_fields_in_order_and_cuts_long_arrays() {
        let image = Image {
            height: 2,
            width: 3,
            encoding: "rgb8".into(),
            step: 9,
            data: (0..18).collect(),
            ..Default::default()
        };
        let text = render(&image, 4).unwrap();
        assert!(text.contains("height: 2\nwidth: 3\nencoding: rgb8\n"), "{text}");
        assert!(text.contains("- 3\n- '... 14 more'"), "{text}");
        assert!(text.find("header").unwrap() < text.find("height").unwrap());
    }
}
