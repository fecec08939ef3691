//! `sf-rssm campaign --collectors K`: a round collected by K bridge + node pairs at once while the learner trains
//! on what they record.
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Result, bail};

use super::{CampaignOptions, finished_rounds, learned_collection_flags};
use crate::launch::Launcher;
use crate::train::trainer::{TrainOptions, train_while};

/// Collectors of one round play disjoint blocks of 100 bridge seeds within the round's 1000.
pub(super) const MAX_COLLECTORS: u32 = 10;
const SEEDS_PER_COLLECTOR: u64 = 100;

/// One round's collection by `collectors` bridge + node pairs at once (namespaces /c0, /c1, ..., each recording
/// into its own subfolder of `bags` and playing its own block of seeds), while the learner trains on the
/// finished rounds and on each bag file the collectors close. The nodes reload the run whenever the learner saves it.
pub(super) fn collect_while_learning(
    options: &CampaignOptions,
    phase: &Launcher,
    train_options: &TrainOptions,
    round: u32,
    collectors: u32,
    first_seed: u64,
    bags: &Path,
) -> Result<()> {
    let steps_each = options.collect_steps.div_ceil(collectors as u64);
    eprintln!(
        "[campaign] round {round}: {collectors} collectors of {steps_each} steps each (learned), learning meanwhile"
    );
    let mut learner_options = train_options.clone();
    learner_options.bags = finished_rounds(options)?;
    learner_options.bags.push(bags.to_path_buf());
    learner_options.follow = true;
    let following = AtomicBool::new(true);
    // Collectors stop on the campaign's stop and when the learner fails.
    let halt = AtomicBool::new(false);
    let collecting = Launcher { stop: &halt, ..phase.clone() };
    std::thread::scope(|scope| {
        let learner = scope.spawn(|| {
            let result = train_while(&learner_options, phase.stop, &following);
            if result.is_err() {
                halt.store(true, Ordering::Relaxed);
            }
            result
        });
        let pairs: Vec<_> = (0..collectors)
            .map(|i| {
                let (name, collecting) = (format!("c{i}"), &collecting);
                let namespace = format!("/{name}");
                let seed = (first_seed + SEEDS_PER_COLLECTOR * i as u64).to_string();
                let mut node_args = vec![
                    "--record".to_string(),
                    bags.join(&name).display().to_string(),
                    "--split-minutes".into(),
                    (options.collector_file_s / 60.0).to_string(),
                    "--seed".into(),
                    seed.clone(),
                    "--checkpoint".into(),
                    train_options.out.display().to_string(),
                    "--namespace".into(),
                    namespace.clone(),
                ];
                node_args.extend(learned_collection_flags(options));
                let bridge_args = [
                    "--seed".to_string(),
                    seed,
                    "--max-steps".into(),
                    steps_each.to_string(),
                    "--namespace".into(),
                    namespace,
                ];
                scope
                    .spawn(move || collecting.drive(&format!("round{round:03}_collect_c{i}"), &node_args, &bridge_args))
            })
            .collect();
        while !pairs.iter().all(|p| p.is_finished()) {
            if phase.stop.load(Ordering::Relaxed) {
                halt.store(true, Ordering::Relaxed);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        following.store(false, Ordering::Relaxed);
        let collected: Result<Vec<_>> =
            pairs.into_iter().map(|p| p.join().expect("a collector thread panicked")).collect();
        let learned = learner.join().expect("the learner thread panicked");
        collected?;
        learned?;
        if phase.stop.load(Ordering::Relaxed) {
            bail!("interrupted during round {round}'s collection; run the same command again to continue");
        }
        Ok(())
    })
}
