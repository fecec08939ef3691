//! The node's counters and their `/sf_rssm/diagnostics` form.
use std::collections::{BTreeMap, VecDeque};

use msgs::builtin_interfaces::Time;
use msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use msgs::std_msgs::Header;
use serde::Serialize;

use crate::observation::{Reject, SimStatus};

/// Latencies kept for the percentiles: the most recent ones, so the figure follows the current load.
const LATENCY_WINDOW: usize = 10_000;

#[derive(Debug, Default, Clone, Serialize)]
pub struct EpisodeSummary {
    pub episode: u64,
    pub steps: u64,
    pub episode_return: f64,
    pub terminated: bool,
    pub truncated: bool,
}

#[derive(Debug, Default)]
pub struct NodeStats {
    pub steps: u64,
    pub commands: u64,
    pub publish_errors: u64,
    pub stop_commands: u64,
    pub rejected: BTreeMap<Reject, u64>,
    pub partial_steps_dropped: u64,
    pub late_parts: u64,
    /// Times the simulator restarted (its /clock went back).
    pub sim_restarts: u64,
    /// Complete steps not answered because a newer one completed in the same drain (behind a free-running bridge).
    pub stale_steps_skipped: u64,
    /// The first step's latency, start-up's (the window holds the steady state's).
    pub first_step_latency_ms: Option<f64>,
    pub episodes: Vec<EpisodeSummary>,
    latencies_ms: VecDeque<f64>,
}

/// Latency percentiles over the window, in milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct LatencySummary {
    pub samples: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// The q-quantile (0..=1) of sorted values by the nearest-rank rule; 0 for no values.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

impl NodeStats {
    /// Opens the summary of an episode that starts with this step.
    pub fn begin_episode(&mut self, status: &SimStatus) {
        self.episodes.push(EpisodeSummary { episode: status.episode, ..Default::default() });
    }

    /// Counts an answered step into its episode's summary; says so when the episode ends.
    pub fn count_step(&mut self, status: &SimStatus) {
        self.steps += 1;
        let Some(episode) = self.episodes.last_mut() else { return };
        episode.steps = status.step;
        episode.episode_return += status.reward;
        episode.terminated = status.terminated;
        episode.truncated = status.truncated;
        if status.terminated || status.truncated {
            eprintln!(
                "[sf-rssm] episode {} ended after {} steps ({}), return {:.2}",
                episode.episode,
                episode.steps,
                if status.terminated { "terminated" } else { "time limit" },
                episode.episode_return
            );
        }
    }

    pub fn reject(&mut self, reason: Reject) {
        *self.rejected.entry(reason).or_default() += 1;
    }

    pub fn rejected_total(&self) -> u64 {
        self.rejected.values().sum()
    }

    /// Records a step's latency: the first step's apart (start-up), every later one in the window.
    pub fn record_latency(&mut self, ms: f64) {
        if self.first_step_latency_ms.is_none() {
            self.first_step_latency_ms = Some(ms);
            return;
        }
        if self.latencies_ms.len() == LATENCY_WINDOW {
            self.latencies_ms.pop_front();
        }
        self.latencies_ms.push_back(ms);
    }

    pub fn latency(&self) -> LatencySummary {
        let mut sorted: Vec<f64> = self.latencies_ms.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        LatencySummary {
            samples: sorted.len(),
            p50_ms: percentile(&sorted, 0.5),
            p99_ms: percentile(&sorted, 0.99),
            max_ms: sorted.last().copied().unwrap_or(0.0),
        }
    }

    /// The diagnostics message; WARN while the watchdog is stale or inputs are being rejected. `extra` key/values
    /// (curiosity, recorder counters) follow the node's own.
    pub fn to_message(
        &self,
        stamp: Time,
        policy: &str,
        checkpoint: &str,
        watchdog: &str,
        rejected_recently: bool,
        extra: Vec<(String, String)>,
    ) -> DiagnosticArray {
        let latency = self.latency();
        let mut values: Vec<(String, String)> = vec![
            ("policy".into(), policy.into()),
            ("checkpoint".into(), checkpoint.into()),
            ("watchdog".into(), watchdog.into()),
            ("steps".into(), self.steps.to_string()),
            ("commands".into(), self.commands.to_string()),
            ("stop_commands".into(), self.stop_commands.to_string()),
            ("episodes".into(), self.episodes.len().to_string()),
            ("latency_p50_ms".into(), format!("{:.3}", latency.p50_ms)),
            ("latency_p99_ms".into(), format!("{:.3}", latency.p99_ms)),
            ("rejected_total".into(), self.rejected_total().to_string()),
            ("partial_steps_dropped".into(), self.partial_steps_dropped.to_string()),
            ("late_parts".into(), self.late_parts.to_string()),
            ("publish_errors".into(), self.publish_errors.to_string()),
            ("sim_restarts".into(), self.sim_restarts.to_string()),
        ];
        for reason in Reject::ALL {
            values.push((reason.as_key().into(), self.rejected.get(&reason).copied().unwrap_or(0).to_string()));
        }
        values.extend(extra);
        let (level, message) = match (watchdog, rejected_recently) {
            ("stale", _) => (DiagnosticStatus::LEVEL_WARN, "inputs stale: commanding stop"),
            (_, true) => (DiagnosticStatus::LEVEL_WARN, "rejecting malformed inputs"),
            ("waiting", _) => (DiagnosticStatus::LEVEL_OK, "waiting for the first step"),
            _ => (DiagnosticStatus::LEVEL_OK, "driving"),
        };
        DiagnosticArray {
            header: Header { stamp, frame_id: String::new() },
            status: vec![DiagnosticStatus {
                level,
                name: "sf_rssm".into(),
                message: message.into(),
                hardware_id: "sf_rssm_node".into(),
                values: values.into_iter().map(|(key, value)| KeyValue { key, value }).collect(),
            }],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert_eq!(percentile(&v, 1.0), 100.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
    }

    #[test]
    fn message_carries_every_reject_counter_and_warns() {
        let mut stats = NodeStats::default();
        stats.reject(Reject::ImageWrongSize);
        stats.reject(Reject::ImageWrongSize);
        let msg =
            stats.to_message(Time::default(), "scripted", "none", "ok", true, vec![("curiosity".into(), "0.5".into())]);
        let status = &msg.status[0];
        assert_eq!(status.get("rejected_image_wrong_size"), Some("2"));
        assert_eq!(status.get("rejected_odometry_non_finite"), Some("0"));
        assert_eq!(status.level, DiagnosticStatus::LEVEL_WARN);
        assert_eq!(status.get("curiosity"), Some("0.5"));
    }
}
