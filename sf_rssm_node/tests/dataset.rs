//! Bags written with the project's writer, read back as a dataset: episodes, flags, drops, sampling, errors.
use std::collections::BTreeMap;
use std::path::Path;

use msgs::builtin_interfaces::Time;
use msgs::contract::Topics;
use msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use msgs::nav_msgs::Odometry;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Header;
use rand::SeedableRng;
use sf_rssm_node::data::dataset::{Dataset, DatasetError};
use sf_rssm_node::data::writer::BagWriter;

const W: u32 = 4;
const H: u32 = 3;
const DT_NS: i64 = 200_000_000;

struct Tick {
    tick: i64,
    episode: u64,
    step: u64,
    terminated: bool,
    truncated: bool,
    with_action: bool,
}

fn header(tick: i64) -> Header {
    Header { stamp: Time::from_nanos(tick * DT_NS), frame_id: String::new() }
}

fn status(t: &Tick) -> DiagnosticArray {
    let values = [
        ("episode", t.episode.to_string()),
        ("step", t.step.to_string()),
        ("reward", format!("{}", t.tick as f64 * 0.5)),
        ("terminated", t.terminated.to_string()),
        ("truncated", t.truncated.to_string()),
        ("collision_impulse", "0".into()),
        ("lane_offset", "0.1".into()),
        ("heading_error", "0".into()),
        ("progress", "4".into()),
        ("backend", "test".into()),
        ("condition", "default".into()),
        ("dt", "0.2".into()),
    ];
    let values = values.into_iter().map(|(k, v)| KeyValue { key: k.into(), value: v }).collect();
    DiagnosticArray {
        header: header(t.tick),
        status: vec![DiagnosticStatus { name: "sim".into(), values, ..Default::default() }],
    }
}

fn write_bag(path: &Path, ticks: &[Tick]) {
    write_bag_under(path, ticks, "");
}

/// A bag of `ticks` on the topics under ROS `namespace`, named in its metadata as the node's recorder does.
fn write_bag_under(path: &Path, ticks: &[Tick], namespace: &str) {
    let topics = Topics::in_namespace(namespace, "ego");
    let metadata = if namespace.is_empty() {
        BTreeMap::new()
    } else {
        BTreeMap::from([("namespace".to_string(), namespace.to_string()), ("role".to_string(), "ego".to_string())])
    };
    let mut bag = BagWriter::create(path, &topics.all(), &metadata).unwrap();
    for t in ticks {
        write_tick(&mut bag, &topics, t, true);
    }
    bag.finish().unwrap();
}

/// Writes tick `t`'s observation and, with `observation_too` false, only its action (its parts split over files).
fn write_tick(bag: &mut BagWriter, topics: &Topics, t: &Tick, observation_too: bool) {
    let ns = (t.tick * DT_NS) as u64;
    if observation_too {
        let image = Image {
            header: header(t.tick),
            width: W,
            height: H,
            encoding: "rgb8".into(),
            step: W * 3,
            data: vec![t.tick as u8; (W * H * 3) as usize],
            ..Default::default()
        };
        let mut odom = Odometry { header: header(t.tick), ..Default::default() };
        odom.twist.twist.linear.x = 20.0;
        bag.write(&topics.sim_status, ns, ns, &msgs::encode(&status(t)).unwrap()).unwrap();
        bag.write(&topics.odometry, ns, ns, &msgs::encode(&odom).unwrap()).unwrap();
        bag.write(&topics.camera, ns, ns, &msgs::encode(&image).unwrap()).unwrap();
    }
    if t.with_action {
        let joy = Joy { header: header(t.tick), axes: vec![t.tick as f32 / 100.0, -0.5], buttons: vec![] };
        bag.write(&topics.action, ns + 1, ns, &msgs::encode(&joy).unwrap()).unwrap();
    }
}

/// File `index` of recording `recording`, as the node's recorder splits one: `ticks`, with the first tick's
/// observation left to the file before (`straddles`) and, for the last file, the clean stop's mark.
fn write_recording_file(path: &Path, recording: &str, index: u32, ticks: &[Tick], straddles: bool, last: bool) {
    let topics = Topics::in_namespace("", "ego");
    let metadata = BTreeMap::from([
        ("recording".to_string(), recording.to_string()),
        ("file_index".to_string(), index.to_string()),
    ]);
    let mut bag = BagWriter::create(path, &topics.all(), &metadata).unwrap();
    for (i, t) in ticks.iter().enumerate() {
        write_tick(&mut bag, &topics, t, !(straddles && i == 0));
    }
    if let Some(next) = ticks.last().filter(|_| !last) {
        // The next tick's observation lands in this file, its action in the next one.
        let next = Tick { tick: next.tick + 1, step: next.step + 1, with_action: false, ..*next };
        write_tick(&mut bag, &topics, &next, true);
    }
    if last {
        bag.end_metadata(BTreeMap::from([("last_file".to_string(), "true".to_string())])).unwrap();
    }
    bag.finish().unwrap();
}

/// Episode 0: ticks 0..=4, terminated at 4. Episode 1: ticks 5..=9, truncated at 9; tick 7 lost its action.
fn two_episodes() -> Vec<Tick> {
    (0..10)
        .map(|tick| {
            let (episode, step) = if tick < 5 { (0, tick as u64) } else { (1, tick as u64 - 5) };
            Tick { tick, episode, step, terminated: tick == 4, truncated: tick == 9, with_action: tick != 7 }
        })
        .collect()
}

fn load(dir: &Path) -> Dataset {
    Dataset::load(&[dir.to_path_buf()], "ego", None).unwrap()
}

#[test]
fn episodes_flags_and_drops_come_back_in_order() {
    let dir = tempfile::tempdir().unwrap();
    write_bag(&dir.path().join("a.mcap"), &two_episodes());
    let d = load(dir.path());
    assert_eq!(d.len(), 9, "tick 7 has no action and is dropped");
    assert_eq!(d.stats.align.dropped_steps, 1);
    assert_eq!(d.stats.episodes, 2);
    assert_eq!(d.episode_starts(), vec![0, 5]);
    let stamps: Vec<i64> = d.info.iter().map(|i| i.stamp_ns / DT_NS).collect();
    assert_eq!(stamps, vec![0, 1, 2, 3, 4, 5, 6, 8, 9]);
    assert_eq!(d.steps.is_terminal, vec![false, false, false, false, true, false, false, false, false]);
    assert_eq!(d.steps.is_last, vec![false, false, false, false, true, false, false, false, true]);
    assert_eq!(d.image(7), &[8u8; (W * H * 3) as usize][..], "frame of tick 8, not a neighbour's");
    assert_eq!(d.steps.actions[7], [0.08, -0.5]);
    assert_eq!(d.steps.rewards[7], 4.0);
    assert_eq!(d.steps.images.len(), 9 * (W * H * 3) as usize, "images stay uint8, one copy");
}

#[test]
fn bags_of_collectors_under_namespaces_in_subfolders_load_together() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["c0", "c1"] {
        std::fs::create_dir(dir.path().join(name)).unwrap();
        write_bag_under(&dir.path().join(name).join("a.mcap"), &two_episodes(), &format!("/{name}"));
    }
    write_bag(&dir.path().join("plain.mcap"), &two_episodes());
    let d = load(dir.path());
    assert_eq!(d.stats.files, 3);
    assert_eq!(d.len(), 3 * 9, "every file's steps, each read under its own namespace");
    assert_eq!(d.stats.undecodable, 0);
}

#[test]
fn a_new_file_starts_a_new_episode_and_mid_episode_starts_are_counted() {
    let dir = tempfile::tempdir().unwrap();
    let ticks = two_episodes();
    write_bag(&dir.path().join("a.mcap"), &ticks[..3]);
    write_bag(&dir.path().join("b.mcap"), &ticks[3..5]);
    let d = load(dir.path());
    assert_eq!(d.episode_starts(), vec![0, 3]);
    assert_eq!(d.stats.partial_episodes, 1, "b.mcap begins at step 3");
    assert_eq!(d.stats.files, 2);
}

#[test]
fn a_split_recording_is_one_stream_whose_straddling_steps_and_episodes_stay_whole() {
    let (whole, split) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let ticks = two_episodes();
    write_recording_file(&whole.path().join("all.mcap"), "r", 0, &ticks, false, true);
    // Tick 3 straddles the first split (observation in f0, action in f1), tick 6 the second.
    write_recording_file(&split.path().join("f0.mcap"), "r", 0, &ticks[..3], false, false);
    write_recording_file(&split.path().join("f1.mcap"), "r", 1, &ticks[3..6], true, false);
    write_recording_file(&split.path().join("f2.mcap"), "r", 2, &ticks[6..], true, true);
    let (a, b) = (load(whole.path()), load(split.path()));
    assert_eq!(b.len(), 9, "every step but tick 7's, which has no action");
    assert_eq!(b.episode_starts(), vec![0, 5]);
    // Compared as printed: the expert's NaN (no label) equals itself there.
    assert_eq!(
        format!("{:?}", (a.info, a.steps, a.stats.episodes)),
        format!("{:?}", (b.info, b.steps, b.stats.episodes))
    );
}

#[test]
fn a_following_learner_keeps_recordings_apart_where_their_files_interleave() {
    let dir = tempfile::tempdir().unwrap();
    let ticks = two_episodes();
    let file = |name: &str| dir.path().join(name);
    write_recording_file(&file("c0_0.mcap"), "c0", 0, &ticks[..2], false, false);
    write_recording_file(&file("c1_0.mcap"), "c1", 0, &ticks[..2], false, false);
    write_recording_file(&file("c0_1.mcap"), "c0", 1, &ticks[2..4], true, false);
    let mut d = Dataset::empty(None);
    for name in ["c0_0.mcap", "c1_0.mcap", "c0_1.mcap"] {
        d.add_files(&[file(name)], "ego").unwrap();
    }
    assert_eq!(d.len(), 2 + 2 + 2, "tick 2 straddled c0's split and came out whole; each recording's next is open");
    assert_eq!(d.stats.episodes, 2, "one episode each: c0's goes on across its split");
    assert_eq!(
        d.steps.is_first,
        vec![true, false, true, false, true, false],
        "a sequence never runs across recordings"
    );
    assert_eq!(d.finish_recordings(), 0, "the open ticks have only their observation: nothing to settle");
    assert_eq!(d.stats.align.dropped_steps, 2, "c0's tick 4 and c1's tick 2, whose actions never came");
}

#[test]
fn sampled_windows_have_the_right_shape_and_reset_at_boundaries() {
    let dir = tempfile::tempdir().unwrap();
    write_bag(&dir.path().join("a.mcap"), &two_episodes());
    let d = load(dir.path());
    let b = d.windows(&[3, 0], 4);
    assert_eq!(b.steps.images.len(), 2 * 4 * (W * H * 3) as usize);
    // The window from index 3 crosses into episode 1 at index 5, its third element.
    assert_eq!(&b.steps.is_first[..4], &[true, false, true, false]);
    assert_eq!(&b.steps.is_first[4..], &[true, false, false, false]);
    assert_eq!(b.steps.images[0], 3);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let sampled = d.sample(16, 9, 0.0, &mut rng).unwrap();
    assert_eq!(sampled.steps.rewards.len(), 16 * 9);
    assert!(matches!(d.sample(1, 10, 0.0, &mut rng), Err(DatasetError::TooShort { have: 9, length: 10 })));
}

#[test]
fn uniform_starts_cover_every_valid_window() {
    let dir = tempfile::tempdir().unwrap();
    write_bag(&dir.path().join("a.mcap"), &two_episodes());
    let d = load(dir.path());
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut seen = [0usize; 9];
    for _ in 0..600 {
        let b = d.sample(1, 4, 0.0, &mut rng).unwrap();
        let first_tick = b.steps.images[0] as i64;
        seen[d.info.iter().position(|i| i.stamp_ns / DT_NS == first_tick).unwrap()] += 1;
    }
    // Starts 0..=5 are valid (9 steps, windows of 4): each about 100 times, none beyond.
    assert!(seen[..6].iter().all(|&n| (60..=140).contains(&n)), "{seen:?}");
    assert!(seen[6..].iter().all(|&n| n == 0), "{seen:?}");
}

#[test]
fn windows_drawn_around_endings_hold_the_termination_anywhere_and_the_rest_stay_uniform() {
    let dir = tempfile::tempdir().unwrap();
    write_bag(&dir.path().join("a.mcap"), &two_episodes());
    let d = load(dir.path());
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let start_of = |b: &sf_rssm_node::data::batch::Batch, window: usize| {
        let first_tick = b.steps.images[window * 4 * (W * H * 3) as usize] as i64;
        d.info.iter().position(|i| i.stamp_ns / DT_NS == first_tick).unwrap()
    };
    let (mut around, mut uniform) = ([0usize; 9], [0usize; 9]);
    for _ in 0..600 {
        // Half of a batch of 2: the first window holds the termination, the second is uniform.
        let b = d.sample(2, 4, 0.5, &mut rng).unwrap();
        around[start_of(&b, 0)] += 1;
        uniform[start_of(&b, 1)] += 1;
        assert!(b.steps.is_terminal[..4].contains(&true), "the first window holds the termination");
    }
    // The termination is step 4 (the truncation at step 8 is no ending): starts 1..=4 put it at each place.
    assert!(around[1..5].iter().all(|&n| (100..=200).contains(&n)), "{around:?}");
    assert_eq!(around[0] + around[5..].iter().sum::<usize>(), 0, "{around:?}");
    assert!(uniform[..6].iter().all(|&n| (60..=140).contains(&n)), "{uniform:?}");
}

#[test]
fn a_cut_off_bag_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    write_bag(&path, &two_episodes());
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = Dataset::load(std::slice::from_ref(&path), "ego", None).unwrap_err().to_string();
    assert!(err.contains("cut off while recording") && err.contains("bag recover"), "{err}");
    let err = Dataset::load(&[dir.path().join("nothing.mcap")], "ego", None).unwrap_err().to_string();
    assert!(err.ends_with("nothing.mcap: no such file or folder"), "{err}");
}

#[test]
fn recover_of_a_cut_file_keeps_its_complete_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    let topics = Topics::for_role("ego");
    let mut bag = BagWriter::create(&path, &topics.all(), &BTreeMap::new()).unwrap();
    for (i, t) in two_episodes().iter().enumerate() {
        let joy = Joy { header: header(t.tick), axes: vec![0.0, 0.0], buttons: vec![] };
        bag.write(&topics.action, i as u64, i as u64, &msgs::encode(&joy).unwrap()).unwrap();
        if i == 5 {
            bag.flush().unwrap();
        }
    }
    bag.flush().unwrap();
    let flushed_len = std::fs::metadata(&path).unwrap().len() as usize;
    bag.finish().unwrap();
    // Cut the file back to what was on disk after the last flush, as a SIGKILL would leave it.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..flushed_len]).unwrap();
    let out = dir.path().join("b.mcap");
    let report = sf_rssm_node::data::recover::recover(&path, &out).unwrap();
    assert!(!report.input_complete);
    assert_eq!(report.messages, 10);
    let recovered = sf_rssm_node::data::bag::Bag::open(&out).unwrap();
    assert!(recovered.is_complete());
    assert_eq!(recovered.messages().unwrap().filter(Result::is_ok).count(), 10);
}
