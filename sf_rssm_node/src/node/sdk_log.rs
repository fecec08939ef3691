//! The Foxglove SDK reports the clients it refuses or drops (garbage frames, unknown channels, a full outbox)
//! through `tracing` events. This subscriber writes them to the node's stderr, each kind (one call site in the
//! SDK) the first time and then at its 2nd, 4th, 8th ... occurrence, so a client sending garbage in a loop is
//! seen without flooding the log.
use std::collections::HashMap;
use std::fmt::{Debug, Write as _};
use std::sync::Mutex;

use tracing::field::{Field, Visit};
use tracing::span::{Attributes, Id, Record};
use tracing::{Event, Level, Metadata, Subscriber, callsite};

/// Installs the forwarder as the process's `tracing` subscriber, unless one is installed already.
pub fn forward_sdk_reports() {
    let _ = tracing::subscriber::set_global_default(SdkLog::writing_to(|line| eprintln!("{line}")));
}

struct SdkLog {
    seen: Mutex<HashMap<callsite::Identifier, u64>>,
    write: fn(String),
}

impl SdkLog {
    fn writing_to(write: fn(String)) -> SdkLog {
        SdkLog { seen: Mutex::default(), write }
    }

    /// How many times this event's call site has fired, this one included.
    fn count(&self, event: &Event<'_>) -> u64 {
        let mut seen = self.seen.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let count = seen.entry(event.metadata().callsite()).or_default();
        *count += 1;
        *count
    }
}

/// An event's message followed by its other fields as `name=value`.
#[derive(Default)]
struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn Debug) {
        let separator = if self.0.is_empty() { "" } else { " " };
        let _ = match field.name() {
            "message" => write!(self.0, "{separator}{value:?}"),
            name => write!(self.0, "{separator}{name}={value:?}"),
        };
    }
}

impl Subscriber for SdkLog {
    fn enabled(&self, metadata: &Metadata<'_>) -> bool {
        metadata.is_event() && *metadata.level() <= Level::INFO && metadata.target().starts_with("foxglove")
    }

    fn event(&self, event: &Event<'_>) {
        let count = self.count(event);
        if !count.is_power_of_two() {
            return;
        }
        let mut text = Text::default();
        event.record(&mut text);
        let times = if count > 1 { format!(" (seen {count} times)") } else { String::new() };
        let level = event.metadata().level().as_str().to_lowercase();
        (self.write)(format!("[sf-rssm] foxglove {level}: {}{times}", text.0));
    }

    // The SDK's spans carry nothing the log needs.
    fn new_span(&self, _: &Attributes<'_>) -> Id {
        Id::from_u64(1)
    }
    fn record(&self, _: &Id, _: &Record<'_>) {}
    fn record_follows_from(&self, _: &Id, _: &Id) {}
    fn enter(&self, _: &Id) {}
    fn exit(&self, _: &Id) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    static WRITTEN: Mutex<Vec<String>> = Mutex::new(Vec::new());

    #[test]
    fn each_kind_of_report_is_written_the_first_time_and_at_powers_of_two() {
        let log = SdkLog::writing_to(|line| WRITTEN.lock().unwrap().push(line));
        tracing::subscriber::with_default(log, || {
            for client in 0..9 {
                tracing::error!(target: "foxglove::websocket", "Invalid message from {client}");
                tracing::info!(target: "foxglove::websocket", client, "Registered client");
            }
            tracing::error!(target: "sf_rssm", "not the SDK's");
            tracing::debug!(target: "foxglove::websocket", "too verbose");
        });
        let written = WRITTEN.lock().unwrap();
        let invalid: Vec<_> = written.iter().filter(|l| l.contains("Invalid message")).collect();
        assert_eq!(invalid.len(), 4, "the 1st, 2nd, 4th and 8th of nine: {written:?}");
        assert_eq!(invalid[0], "[sf-rssm] foxglove error: Invalid message from 0");
        assert_eq!(invalid[3], "[sf-rssm] foxglove error: Invalid message from 7 (seen 8 times)");
        assert!(written.iter().any(|l| l == "[sf-rssm] foxglove info: Registered client client=0"), "{written:?}");
        assert_eq!(written.len(), 8, "nothing from other targets or below info: {written:?}");
    }
}
