//! Starting the node and a lockstep bridge together, like a ROS launch file: `campaign` and `evaluate` drive
//! every phase through a [`Launcher`]. Each process logs to a file of its own; the node is stopped with SIGINT
//! (a user's Ctrl-C) once the bridge has finished, so both write their summaries.
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context as _, Result, anyhow, bail};

/// The venv's `sim-bridge` beside this checkout's `target/release/sf-rssm`.
pub fn default_bridge() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    let root = exe.ancestors().nth(3).map(Path::to_path_buf).unwrap_or_default();
    root.join(".venv").join("bin").join("sim-bridge")
}

#[derive(Clone)]
pub struct Launcher<'a> {
    /// sf-rssm itself, found once at the start: a rebuild during a long run replaces the file, and the running
    /// process's own path then reads as deleted.
    pub exe: PathBuf,
    pub bridge: PathBuf,
    /// Flags every bridge gets before a phase's own (a config file, the scenario, the episode length).
    pub bridge_flags: Vec<String>,
    /// Where each phase's logs and bridge summary go.
    pub logs: PathBuf,
    /// Set (by Ctrl-C) to end the running phase early; it then fails with "interrupted".
    pub stop: &'a AtomicBool,
}

fn interrupt(child: &mut Child) {
    // Safety: sending SIGINT to our own child process.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
}

impl<'a> Launcher<'a> {
    /// A launcher of this sf-rssm and `bridge`, logging into `logs`.
    pub fn new(bridge: &Path, bridge_flags: Vec<String>, logs: PathBuf, stop: &'a AtomicBool) -> Result<Self> {
        let exe = std::env::current_exe().context("finding sf-rssm itself")?;
        Ok(Launcher { exe, bridge: bridge.to_path_buf(), bridge_flags, logs, stop })
    }

    fn log(&self, name: &str) -> Result<std::fs::File> {
        std::fs::create_dir_all(&self.logs)?;
        std::fs::File::create(self.logs.join(name)).with_context(|| format!("creating the log {name}"))
    }

    /// Where the bridge of the phase `name` writes its summary.
    pub fn summary_file(&self, name: &str) -> PathBuf {
        self.logs.join(format!("{name}_bridge.json"))
    }

    /// Runs the node with `node_args` against a lockstep bridge with `bridge_args`; returns the bridge summary.
    pub fn drive(&self, name: &str, node_args: &[String], bridge_args: &[String]) -> Result<serde_json::Value> {
        let summary = self.summary_file(name);
        let node_log = self.log(&format!("{name}_node.log"))?;
        let mut node = Command::new(&self.exe)
            .arg("drive")
            .args(node_args)
            .stdout(node_log.try_clone()?)
            .stderr(node_log)
            .spawn()
            .context("starting sf-rssm drive")?;
        let bridge_log = self.log(&format!("{name}_bridge.log"))?;
        let bridge = Command::new(&self.bridge)
            .args(&self.bridge_flags)
            .args(bridge_args)
            .arg("--summary")
            .arg(&summary)
            .stdin(Stdio::null())
            .stdout(bridge_log.try_clone()?)
            .stderr(bridge_log)
            .spawn()
            .with_context(|| format!("starting the bridge {}", self.bridge.display()));
        let result = bridge.and_then(|mut bridge| {
            loop {
                if self.stop.load(Ordering::Relaxed) {
                    interrupt(&mut bridge);
                }
                if let Some(status) = bridge.try_wait()? {
                    break Ok(status);
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        });
        interrupt(&mut node);
        let node_status = node.wait()?;
        let status = result?;
        if self.stop.load(Ordering::Relaxed) {
            bail!("interrupted during {name}; run the same command again to continue");
        }
        if !status.success() {
            bail!("the bridge failed in {name} ({status}); see {}", self.logs.display());
        }
        if !node_status.success() {
            bail!("the node failed in {name} ({node_status}); see {}", self.logs.display());
        }
        let text = std::fs::read_to_string(&summary)?;
        serde_json::from_str(&text).map_err(|e| anyhow!("{}: {e}", summary.display()))
    }
}
