//! How many intra-op threads training uses, chosen from the cores other processes leave free.
//!
//! libtorch spreads each large op over OpenMP threads (libgomp, from the PyTorch wheel), and libgomp's threads
//! spin for a few milliseconds at every barrier before they sleep. On an idle machine that is the fastest
//! setting; when another process holds one of the cores, the thread everyone waits for must wait for a time
//! slice at every op, and two threads train five times slower than one (BENCHMARKS.md `contention`; a passive
//! wait policy costs half the idle speed instead). So unless the user fixes the count (`--threads`, or
//! `OMP_NUM_THREADS`), the trainer re-chooses it before each update: one thread per core that the other
//! processes left idle over the last quarter second or more (read from `/proc/stat`, minus this process's own time).
use std::time::{Duration, Instant};

/// The shortest window the others' load is measured over: `/proc/stat` counts in 10 ms ticks, and a shorter window
/// (100 ms) let brief bursts of other processes cost about 7% of the idle speed (BENCHMARKS.md `contention`).
const MIN_WINDOW: Duration = Duration::from_millis(250);
/// A core counts as taken when others use more than this fraction of it (one spinning process ~ 1.0).
const TAKEN_ABOVE: f64 = 0.7;

/// Busy and total clock ticks of the cores this process may run on, and this process's own ticks.
#[derive(Debug, Clone, Copy)]
struct Ticks {
    busy: u64,
    total: u64,
    own: u64,
}

fn read_ticks(cpus: &[usize]) -> Option<Ticks> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let (mut busy, mut total) = (0, 0);
    for line in stat.lines() {
        let Some(rest) = line.strip_prefix("cpu") else { continue };
        let mut fields = rest.split_ascii_whitespace();
        let Some(cpu) = fields.next().and_then(|n| n.parse::<usize>().ok()) else { continue };
        if !cpus.contains(&cpu) {
            continue;
        }
        // user nice system idle iowait irq softirq steal (guest time is already inside user).
        let values: Vec<u64> = fields.take(8).filter_map(|v| v.parse().ok()).collect();
        let [user, nice, system, idle, iowait, irq, softirq, steal] = values[..] else { return None };
        busy += user + nice + system + irq + softirq + steal;
        total += user + nice + system + idle + iowait + irq + softirq + steal;
    }
    let own = std::fs::read_to_string("/proc/self/stat").ok()?;
    // After the command name in parentheses: state is field 3, utime 14 and stime 15.
    let after_name: Vec<&str> = own.rsplit_once(')')?.1.split_ascii_whitespace().collect();
    let own = after_name.get(11)?.parse::<u64>().ok()? + after_name.get(12)?.parse::<u64>().ok()?;
    Some(Ticks { busy, total, own })
}

/// The cores this process may run on (its affinity mask).
fn allowed_cpus() -> Vec<usize> {
    // Safety: a zeroed cpu_set_t is a valid empty set, and sched_getaffinity writes at most its size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize).filter(|&cpu| libc::CPU_ISSET(cpu, &set)).collect()
    }
}

/// Threads for `cores` when other processes keep `others` cores busy: at least one, one per core left.
pub fn threads_for(cores: usize, others: f64) -> usize {
    let taken = (others + 1.0 - TAKEN_ABOVE).floor().max(0.0) as usize;
    cores.saturating_sub(taken).max(1)
}

/// Sets the intra-op threads before each update, from the load the other processes put on the machine.
pub struct ThreadGovernor {
    cpus: Vec<usize>,
    /// When the load was last read, and what it was.
    last: (Instant, Ticks),
    /// Whether the first window has been waited out.
    decided: bool,
}

impl ThreadGovernor {
    /// `fixed` (from `--threads`) sets the count once and for all; so does `OMP_NUM_THREADS` in the
    /// environment, which libtorch has read already. Otherwise the count follows the load.
    pub fn new(fixed: Option<usize>) -> Option<ThreadGovernor> {
        if let Some(n) = fixed {
            tch::set_num_threads(n as i32);
            return None;
        }
        if std::env::var_os("OMP_NUM_THREADS").is_some() {
            return None;
        }
        let cpus = allowed_cpus();
        let ticks = read_ticks(&cpus)?;
        (cpus.len() > 1).then(|| ThreadGovernor { cpus, last: (Instant::now(), ticks), decided: false })
    }

    /// Re-chooses the thread count when at least [`MIN_WINDOW`] passed since the last look; returns it. The
    /// first call waits out the rest of its window (at most [`MIN_WINDOW`], once): two threads beside a busy core
    /// would make the first update several times slower than that wait.
    pub fn adjust(&mut self) -> usize {
        let (at, before) = self.last;
        if !self.decided {
            std::thread::sleep(MIN_WINDOW.saturating_sub(at.elapsed()));
            self.decided = true;
        }
        let now = Instant::now();
        if now.duration_since(at) >= MIN_WINDOW
            && let Some(ticks) = read_ticks(&self.cpus)
        {
            let total = ticks.total.saturating_sub(before.total).max(1) as f64;
            let others = ticks.busy.saturating_sub(before.busy).saturating_sub(ticks.own - before.own) as f64;
            tch::set_num_threads(threads_for(self.cpus.len(), others / total * self.cpus.len() as f64) as i32);
            self.last = (now, ticks);
        }
        tch::get_num_threads() as usize
    }
}

/// One line for a run's log: the intra-op threads and whether they follow the load.
pub fn describe(governor: Option<&ThreadGovernor>) -> String {
    let threads = tch::get_num_threads();
    let plural = if threads == 1 { "" } else { "s" };
    match governor {
        Some(g) => format!("{threads} intra-op thread{plural} for now, 1 to {} by the load", g.cpus.len()),
        None => format!("{threads} intra-op thread{plural}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_core_counts_as_taken_when_others_use_most_of_it() {
        assert_eq!(threads_for(2, 0.0), 2);
        assert_eq!(threads_for(2, 0.6), 2); // a bridge between steps
        assert_eq!(threads_for(2, 0.75), 1);
        assert_eq!(threads_for(2, 1.0), 1); // one spinning process
        assert_eq!(threads_for(2, 2.0), 1); // never fewer than one
        assert_eq!(threads_for(8, 2.9), 5);
    }

    #[test]
    fn the_machine_reads_back_its_cores_and_ticks() {
        let cpus = allowed_cpus();
        assert!(!cpus.is_empty());
        let ticks = read_ticks(&cpus).expect("/proc/stat and /proc/self/stat");
        assert!(ticks.total >= ticks.busy && ticks.busy > 0, "{ticks:?}");
    }
}
