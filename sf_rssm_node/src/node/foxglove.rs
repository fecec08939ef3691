//! `drive --foxglove [ADDR:]PORT`: every topic the node subscribes to and publishes, served live over the Foxglove
//! WebSocket protocol by the Foxglove SDK's server, for Foxglove or Lichtblick. Each topic is a channel of its ROS
//! type, CDR-encoded with the ros2msg schema the recorder writes, so a viewer decodes the very bytes of the ROS
//! topic and the layout that opens a recorded bag opens the live node too. One channel is the viewer's own:
//! `/sf_rssm/comparison`, the step's camera | the model's prediction of it | their absolute difference, side by side.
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
use msgs::builtin_interfaces::Time;
use msgs::contract::TopicSpec;
use msgs::sensor_msgs::Image;
use msgs::{CdrError, RosMessage};

use super::outgoing;
use super::recorder::{Encode, unix_nanos};
use crate::observation::CameraFrame;

/// Messages the queue holds before it drops (about 170 steps).
const QUEUE_CAPACITY: usize = 1024;
/// Messages the SDK keeps per client before it drops that client's oldest.
const CLIENT_BACKLOG: usize = 256;
/// The viewer's side-by-side channel (a sensor_msgs/Image three frames wide).
pub const COMPARISON_TOPIC: &str = "/sf_rssm/comparison";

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
        let comparison = (COMPARISON_TOPIC.to_string(), Image::TYPE_NAME);
        for (name, type_name) in topics.iter().map(|t| (t.name.clone(), t.type_name)).chain([comparison]) {
            let schema = Schema::new(type_name, "ros2msg", msgs::schema_text(type_name)?.into_bytes());
            let channel = context
                .channel_builder(name.as_str())
                .message_encoding("cdr")
                .schema(schema)
                .build_raw()
                .map_err(|e| anyhow!("Foxglove channel {name}: {e}"))?;
            channels.insert(name, channel);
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
    pub fn publish<M: Encode + 'static>(&self, topic: &str, logged: SystemTime, message: M) {
        let Some(sender) = &self.sender else { return };
        let entry = Entry { topic: topic.to_string(), log_time: unix_nanos(logged), message: Box::new(message) };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = sender.try_send(entry) {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Viewer {
    /// Queues the side-by-side comparison of a step's camera and the model's prediction of it.
    pub fn compare(&self, stamp: Time, frame_id: &str, camera: &CameraFrame, prediction: &CameraFrame) {
        let comparison = Comparison {
            stamp,
            frame_id: frame_id.to_string(),
            camera: camera.clone(),
            prediction: prediction.clone(),
        };
        self.publish(COMPARISON_TOPIC, SystemTime::now(), comparison);
    }
}

/// A camera frame and its prediction, composed into one image on the viewer thread.
struct Comparison {
    stamp: Time,
    frame_id: String,
    camera: CameraFrame,
    prediction: CameraFrame,
}

impl Comparison {
    /// `camera | prediction | |camera - prediction|`, row by row (both rgb8 of one size, else the camera alone).
    fn image(&self) -> Image {
        let (camera, prediction) = (&self.camera, &self.prediction);
        let same = camera.width == prediction.width && camera.height == prediction.height;
        let row = camera.width as usize * 3;
        let mut rgb = Vec::with_capacity(camera.rgb.len() * 3);
        for (real, predicted) in camera.rgb.chunks_exact(row).zip(prediction.rgb.chunks_exact(row)).filter(|_| same) {
            rgb.extend_from_slice(real);
            rgb.extend_from_slice(predicted);
            rgb.extend(real.iter().zip(predicted).map(|(a, b)| a.abs_diff(*b)));
        }
        let frame = if same && rgb.len() == camera.rgb.len() * 3 {
            CameraFrame { width: camera.width * 3, height: camera.height, rgb }
        } else {
            camera.clone()
        };
        outgoing::prediction(self.stamp, self.frame_id.clone(), frame)
    }
}

impl Encode for Comparison {
    fn encode(&self) -> Result<Vec<u8>, CdrError> {
        msgs::encode(&self.image())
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
    use super::*;

    #[test]
    fn the_comparison_is_camera_prediction_and_difference_side_by_side() {
        let camera = CameraFrame { width: 2, height: 1, rgb: vec![10, 20, 30, 40, 50, 60] };
        let prediction = CameraFrame { width: 2, height: 1, rgb: vec![15, 20, 25, 40, 0, 255] };
        let comparison = Comparison { stamp: Time::default(), frame_id: "c".into(), camera, prediction };
        let image = comparison.image();
        assert_eq!((image.width, image.height, image.step), (6, 1, 18));
        assert_eq!(image.data, [10, 20, 30, 40, 50, 60, 15, 20, 25, 40, 0, 255, 5, 0, 5, 0, 50, 195]);
        let odd = Comparison { prediction: CameraFrame { width: 1, height: 1, rgb: vec![0; 3] }, ..comparison };
        assert_eq!(odd.image().width, 2, "a prediction of another size shows the camera alone");
    }

    #[test]
    fn an_address_is_a_port_or_a_host_and_port() {
        assert_eq!(parse_address("8765"), Ok(("127.0.0.1".into(), 8765)));
        assert_eq!(parse_address("0.0.0.0:9000"), Ok(("0.0.0.0".into(), 9000)));
        assert_eq!(parse_address("[::1]:9000"), Ok(("::1".into(), 9000)));
        assert!(parse_address("localhost:http").is_err() && parse_address("70000").is_err());
    }
}
