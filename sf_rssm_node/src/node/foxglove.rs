//! `drive --foxglove [ADDR:]PORT`: every topic the node subscribes to and publishes, served live over the Foxglove
//! WebSocket protocol by the Foxglove SDK's server, for Foxglove or Lichtblick. Each topic is a channel of its ROS
//! type, CDR-encoded with the ros2msg schema the recorder writes, so a viewer decodes the very bytes of the ROS
//! topic and the layout that opens a recorded bag opens the live node too.
//!
//! Serving never costs the control path a wait: the control loop hands each message to a bounded queue with
//! `try_send` (a full queue counts a drop); the viewer thread encodes a message only when a client subscribes to
//! its channel and logs it to the SDK, which queues per client and drops a slow client's oldest messages. The
//! SDK's server runs on a runtime of one worker thread.
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::SystemTime;

use anyhow::{Context as _, Result, anyhow};
use foxglove::{Context, RawChannel, Schema, WebSocketServer};
use msgs::RosMessage;
use msgs::contract::TopicSpec;

use super::recorder::{Encode, unix_nanos};

/// Messages the queue holds before it drops (about 170 steps).
const QUEUE_CAPACITY: usize = 1024;
/// Messages the SDK keeps per client before it drops that client's oldest.
const CLIENT_BACKLOG: usize = 256;

/// Where `--foxglove` serves: `PORT` alone binds 127.0.0.1.
pub fn parse_address(text: &str) -> Result<(String, u16), String> {
    let (host, port) = match text.rsplit_once(':') {
        Some((host, port)) => (host.trim_matches(['[', ']']).to_string(), port),
        None => ("127.0.0.1".to_string(), text),
    };
    let port = port.parse::<u16>().map_err(|_| format!("{text:?}: expected [ADDR:]PORT, e.g. 8765 or 0.0.0.0:8765"))?;
    Ok((host, port))
}

#[derive(Debug, Default)]
pub struct ViewerStats {
    pub sent: AtomicU64,
    pub dropped: AtomicU64,
}

struct Entry {
    topic: String,
    log_time: u64,
    message: Box<dyn Encode>,
}

pub struct Viewer {
    sender: Option<SyncSender<Entry>>,
    thread: Option<JoinHandle<()>>,
    pub stats: Arc<ViewerStats>,
    pub port: u16,
    _runtime: tokio::runtime::Runtime,
}

impl Viewer {
    /// Starts the server on `host:port` (port 0 picks a free one) with a channel for each of `topics`.
    pub fn start(host: &str, port: u16, topics: &[TopicSpec]) -> Result<Viewer> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("sf-rssm-foxglove")
            .enable_all()
            .build()
            .context("starting the Foxglove server's runtime")?;
        let context = Context::new();
        let mut channels = BTreeMap::new();
        for topic in topics {
            let schema = Schema::new(topic.type_name, "ros2msg", msgs::schema_text(topic.type_name)?.into_bytes());
            let channel = context
                .channel_builder(topic.name.as_str())
                .message_encoding("cdr")
                .schema(schema)
                .build_raw()
                .map_err(|e| anyhow!("Foxglove channel {}: {e}", topic.name))?;
            channels.insert(topic.name.clone(), channel);
        }
        let server = WebSocketServer::new()
            .name("sf-rssm")
            .context(&context)
            .bind(host, port)
            .message_backlog_size(CLIENT_BACKLOG)
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|e| anyhow!("serving Foxglove on {host}:{port}: {e}"))?;
        let port = server.port();
        let stats = Arc::new(ViewerStats::default());
        let (sender, receiver) = mpsc::sync_channel::<Entry>(QUEUE_CAPACITY);
        let thread_stats = stats.clone();
        let thread = std::thread::Builder::new()
            .name("sf-rssm-viewer".into())
            .spawn(move || {
                // The context owns the channels' registration with the server: both live as long as messages come.
                let (_context, _server) = (context, server);
                for entry in receiver {
                    log(&channels, entry, &thread_stats);
                }
            })
            .context("starting the viewer thread")?;
        Ok(Viewer { sender: Some(sender), thread: Some(thread), stats, port, _runtime: runtime })
    }

    /// Queues one message for the viewers; never blocks.
    pub fn publish<M: RosMessage + Send + 'static>(&self, topic: &str, logged: SystemTime, message: M) {
        let Some(sender) = &self.sender else { return };
        let entry = Entry { topic: topic.to_string(), log_time: unix_nanos(logged), message: Box::new(message) };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = sender.try_send(entry) {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Encodes and logs `entry` if a client subscribes to its channel.
fn log(channels: &BTreeMap<String, Arc<RawChannel>>, entry: Entry, stats: &ViewerStats) {
    let Some(channel) = channels.get(&entry.topic).filter(|c| c.has_sinks()) else { return };
    if let Ok(payload) = entry.message.encode() {
        channel.log_with_meta(&payload, foxglove::PartialMetadata { log_time: Some(entry.log_time) });
        stats.sent.fetch_add(1, Ordering::Relaxed);
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        self.sender.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_address;

    #[test]
    fn an_address_is_a_port_or_a_host_and_port() {
        assert_eq!(parse_address("8765"), Ok(("127.0.0.1".into(), 8765)));
        assert_eq!(parse_address("0.0.0.0:9000"), Ok(("0.0.0.0".into(), 9000)));
        assert_eq!(parse_address("[::1]:9000"), Ok(("::1".into(), 9000)));
        assert!(parse_address("localhost:http").is_err() && parse_address("70000").is_err());
    }
}
