//! `drive --foxglove [ADDR:]PORT`: every topic the node subscribes to and publishes, served live over the Foxglove
//! WebSocket protocol by the Foxglove SDK's server, for Foxglove or Lichtblick. Each topic is a channel of its ROS
//! type, CDR-encoded with the ros2msg schema the recorder writes, so a viewer decodes the very bytes of the ROS
//! topic and the layout that opens a recorded bag opens the live node too. Two channels are the viewer's own:
//! `/sf_rssm/comparison`, the step's camera | the model's prediction of it | their absolute difference, side by
//! side, and `/sf_rssm/scene`, a Foxglove `SceneUpdate` with the ego and the vehicle its front radar sees as boxes.
//!
//! Serving never costs the control path a wait: the control loop hands messages to the viewer thread through an
//! [`OffPath`] (a step's messages once its command is out, so the viewer's encoding and sending never share the
//! cores with the step's inference; a full queue counts a drop); the viewer thread encodes a message only when a
//! client subscribes to its channel and logs it to the SDK, which queues per client and drops a slow client's
//! oldest messages. The SDK's server runs on a runtime of one worker thread.
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::SystemTime;

use anyhow::{Context as _, Result, anyhow};
use foxglove::messages::{Color, CubePrimitive, Pose, Quaternion, SceneEntity, SceneUpdate, Vector3};
use foxglove::{Context, RawChannel, Schema, WebSocketServer};
use msgs::builtin_interfaces::Time;
use msgs::contract::TopicSpec;
use msgs::sensor_msgs::Image;
use msgs::{CdrError, RosMessage};

use super::offpath::OffPath;
use super::outgoing;
use super::recorder::{Encode, unix_nanos};
use crate::observation::{CameraFrame, EgoOdometry};

/// Messages the queue holds before it drops (about 170 steps).
const QUEUE_CAPACITY: usize = 1024;
/// Messages the SDK keeps per client before it drops that client's oldest.
const CLIENT_BACKLOG: usize = 256;
/// The viewer's side-by-side channel (a sensor_msgs/Image three frames wide).
pub const COMPARISON_TOPIC: &str = "/sf_rssm/comparison";
/// The viewer's scene channel (foxglove.SceneUpdate, protobuf).
pub const SCENE_TOPIC: &str = "/sf_rssm/scene";
/// A car's box [m]: length, width, height.
const CAR: (f64, f64, f64) = (4.5, 1.8, 1.5);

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
    pub dropped: Arc<AtomicU64>,
}

struct Entry {
    topic: String,
    log_time: u64,
    message: Box<dyn Encode>,
}

pub struct Viewer {
    queue: OffPath<Entry, ()>,
    pub stats: Arc<ViewerStats>,
    pub port: u16,
    _runtime: tokio::runtime::Runtime,
}

impl Viewer {
    /// Starts the server on `host:port` (port 0 picks a free one) with a channel for each of `topics`.
    pub fn start(host: &str, port: u16, topics: &[TopicSpec]) -> Result<Viewer> {
        super::sdk_log::forward_sdk_reports();
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("sf-rssm-foxglove")
            .enable_all()
            .build()
            .context("starting the Foxglove server's runtime")?;
        let context = Context::new();
        let mut channels = BTreeMap::new();
        let comparison = (COMPARISON_TOPIC.to_string(), Image::TYPE_NAME);
        let ros = topics.iter().map(|t| (t.name.clone(), t.type_name)).chain([comparison]);
        let mut specs = Vec::new();
        for (name, type_name) in ros {
            specs.push((
                name,
                "cdr".to_string(),
                Schema::new(type_name, "ros2msg", msgs::schema_text(type_name)?.into_bytes()),
            ));
        }
        let scene_schema = <SceneUpdate as foxglove::Encode>::get_schema().context("the SceneUpdate schema")?;
        specs.push((SCENE_TOPIC.to_string(), <SceneUpdate as foxglove::Encode>::get_message_encoding(), scene_schema));
        for (name, encoding, schema) in specs {
            let channel = context
                .channel_builder(name.as_str())
                .message_encoding(encoding)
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
        let thread_stats = stats.clone();
        let queue = OffPath::spawn("sf-rssm-viewer", QUEUE_CAPACITY, stats.dropped.clone(), move |entries| {
            // The context owns the channels' registration with the server: both live as long as messages come.
            let (_context, _server) = (context, server);
            for entry in entries {
                log(&channels, entry, &thread_stats);
            }
        })?;
        Ok(Viewer { queue, stats, port, _runtime: runtime })
    }

    /// Holds one message for the viewers until [`Viewer::hand_over`]; never blocks.
    pub fn publish<M: Encode + 'static>(&self, topic: &str, logged: SystemTime, message: M) {
        self.queue.push(Entry { topic: topic.to_string(), log_time: unix_nanos(logged), message: Box::new(message) });
    }

    /// Queues the held messages: see [`OffPath::hand_over`].
    pub fn hand_over(&self, step_answered: bool) {
        self.queue.hand_over(step_answered);
    }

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

    /// Queues the scene of a step: the ego at its odometry pose, and the vehicle `lead_gap` metres ahead.
    pub fn scene(&self, odometry: &EgoOdometry, lead_gap: Option<f64>) {
        self.publish(SCENE_TOPIC, SystemTime::now(), Scene { odometry: *odometry, lead_gap });
    }
}

/// The ego and the vehicle its radar sees, as boxes in the odometry frame, made on the viewer thread.
struct Scene {
    odometry: EgoOdometry,
    lead_gap: Option<f64>,
}

impl Scene {
    fn update(&self) -> SceneUpdate {
        let EgoOdometry { x, y, yaw, .. } = self.odometry;
        let (half_sin, half_cos) = (yaw / 2.0).sin_cos();
        let car = |id: &str, x: f64, y: f64, color: Color| SceneEntity {
            frame_id: "map".into(),
            id: id.into(),
            cubes: vec![CubePrimitive {
                pose: Some(Pose {
                    position: Some(Vector3 { x, y, z: CAR.2 / 2.0 }),
                    orientation: Some(Quaternion { x: 0.0, y: 0.0, z: half_sin, w: half_cos }),
                }),
                size: Some(Vector3 { x: CAR.0, y: CAR.1, z: CAR.2 }),
                color: Some(color),
            }],
            ..Default::default()
        };
        let mut entities = vec![car("ego", x, y, Color { r: 0.1, g: 0.6, b: 1.0, a: 1.0 })];
        // The radar's gap is bumper to bumper: the lead's centre is a car length further on, along the ego's heading.
        if let Some(gap) = self.lead_gap.filter(|g| g.is_finite() && *g >= 0.0) {
            let ahead = gap + CAR.0;
            let lead = Color { r: 1.0, g: 0.4, b: 0.1, a: 1.0 };
            entities.push(car("lead", x + ahead * yaw.cos(), y + ahead * yaw.sin(), lead));
        }
        SceneUpdate { deletions: Vec::new(), entities }
    }
}

impl Encode for Scene {
    fn encode(&self) -> Result<Vec<u8>, CdrError> {
        let mut buffer = Vec::new();
        // Protobuf into a growing Vec cannot run out of room, its only failure.
        let _ = foxglove::Encode::encode(&self.update(), &mut buffer);
        Ok(buffer)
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
        let whole = |f: &CameraFrame| f.rgb.len() == f.width as usize * f.height as usize * 3;
        let comparable = camera.width == prediction.width && camera.height == prediction.height;
        let frame = if comparable && whole(camera) && whole(prediction) && camera.width > 0 {
            let mut rgb = Vec::with_capacity(camera.rgb.len() * 3);
            let row = camera.width as usize * 3;
            for (real, predicted) in camera.rgb.chunks_exact(row).zip(prediction.rgb.chunks_exact(row)) {
                rgb.extend_from_slice(real);
                rgb.extend_from_slice(predicted);
                rgb.extend(real.iter().zip(predicted).map(|(a, b)| a.abs_diff(*b)));
            }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_has_the_ego_and_the_lead_a_gap_and_a_car_length_ahead() {
        let odometry = EgoOdometry { x: 10.0, y: 2.0, yaw: std::f64::consts::FRAC_PI_2, speed: 20.0, yaw_rate: 0.0 };
        let update = Scene { odometry, lead_gap: Some(30.0) }.update();
        let centre = |i: usize| update.entities[i].cubes[0].pose.unwrap().position.unwrap();
        assert_eq!(update.entities.len(), 2);
        assert!((centre(0).x - 10.0).abs() < 1e-9 && (centre(0).y - 2.0).abs() < 1e-9);
        assert!((centre(1).x - 10.0).abs() < 1e-9 && (centre(1).y - 36.5).abs() < 1e-9, "{:?}", centre(1));
        assert_eq!(Scene { odometry, lead_gap: None }.update().entities.len(), 1, "an empty road: the ego alone");
    }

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
