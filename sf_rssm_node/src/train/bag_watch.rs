//! The bag files a following learner picks up while collectors record them.
use std::collections::HashSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;

use crate::data::bag::{Bag, bag_files};

/// How often a following learner looks for new bag files.
const FOLLOW_SCAN: Duration = Duration::from_secs(2);

/// The complete bag files under a following learner's folders that it has not loaded yet. A file the recorder
/// is still writing has no footer; it is taken once it is closed (the node splits files by duration).
pub(super) struct BagWatch {
    paths: Vec<PathBuf>,
    loaded: HashSet<PathBuf>,
    last_scan: Option<Instant>,
}

impl BagWatch {
    pub(super) fn new(paths: &[PathBuf]) -> Self {
        BagWatch { paths: paths.to_vec(), loaded: HashSet::new(), last_scan: None }
    }

    pub(super) fn due(&self) -> bool {
        self.last_scan.is_none_or(|t| t.elapsed() >= FOLLOW_SCAN)
    }

    pub(super) fn new_files(&mut self) -> Result<Vec<PathBuf>> {
        self.last_scan = Some(Instant::now());
        // A folder a collector has not created yet holds nothing so far.
        let existing: Vec<PathBuf> = self.paths.iter().filter(|p| p.exists()).cloned().collect();
        let mut files = bag_files(&existing)?;
        files.retain(|f| !self.loaded.contains(f) && Bag::open(f).is_ok_and(|bag| bag.is_complete()));
        self.loaded.extend(files.iter().cloned());
        Ok(files)
    }
}
