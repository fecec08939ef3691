//! `sf-rssm`: a thin dispatcher over the node's subcommands.
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Result;
use clap::{Parser, Subcommand};
use sf_rssm_node::campaign::{CampaignOptions, campaign, format_rounds};
use sf_rssm_node::cli::{DriveArgs, EchoArgs, EvalWmArgs, RecordArgs, TrainArgs};
use sf_rssm_node::data::bag::bag_files_of;
use sf_rssm_node::data::{dataset::Dataset, inspect, recover};
use sf_rssm_node::evaluation::{self, EvaluateOptions};
use sf_rssm_node::node::drive::drive;
use sf_rssm_node::node::echo::echo;
use sf_rssm_node::node::record::{RecordOptions, record};
use sf_rssm_node::train::evaluate::{EvalOptions, evaluate, format_table};
use sf_rssm_node::train::trainer::{TrainOptions, train};

#[derive(Parser)]
#[command(name = "sf-rssm", version, about = "ROS 2 driving node of the SF-RSSM world-model agent")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    Drive(DriveArgs),
    Train(TrainArgs),
    EvalWm(EvalWmArgs),
    /// Collect with the current policy while recording, train on all bags so far, evaluate; R rounds.
    Campaign(CampaignOptions),
    /// Score a learned run and baselines on scenarios x conditions: the CARLA-style return and driving metrics.
    Evaluate(EvaluateOptions),
    /// Inspect, validate, repair and export recorded bags.
    #[command(subcommand)]
    Bag(BagCommand),
    Echo(EchoArgs),
    Record(RecordArgs),
}

#[derive(Subcommand)]
enum BagCommand {
    /// Topics, types, counts, duration, episodes and steps of each bag file (of a folder: each of its files).
    Info {
        /// Bag files or bag folders.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long, default_value = "ego")]
        role: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Validate each bag against MCAP and the contract, and a bag folder's metadata.yaml against its files; exit 1
    /// on any problem, one line each.
    Check {
        /// Bag files or bag folders.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long, default_value = "ego")]
        role: String,
    },
    /// Rewrite a bag that was cut off mid-write into a whole one holding every complete chunk: a file into a new
    /// file, a bag folder into a new folder with its metadata.yaml.
    Recover { input: PathBuf, output: PathBuf },
    /// Export the aligned steps of bags (files or folders) as NumPy .npy arrays.
    Export {
        #[arg(required = true)]
        bags: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "ego")]
        role: String,
    },
}

fn run(cli: Cli, stop: &AtomicBool) -> Result<ExitCode> {
    match cli.command {
        Command::Drive(args) => println!("sf-rssm drive: {}", drive(args.try_into()?, stop)?.one_line()),
        Command::Bag(command) => return bag_command(command),
        Command::Campaign(options) => {
            let results = campaign(&options, stop)?;
            print!("{}", format_rounds(&results));
            println!("wrote {}/rounds.csv and rounds.png", options.out.display());
        }
        Command::Evaluate(options) => {
            let scores = evaluation::evaluate(&options, stop)?;
            print!("{}", evaluation::format_table(&scores));
            println!("wrote {}/evaluation.md, evaluation.json and evaluation.png", options.out.display());
        }
        Command::EvalWm(args) => {
            let options = EvalOptions::try_from(args)?;
            let report = evaluate(&options)?;
            print!("{}", format_table(&report));
            println!("wrote {}/eval.json, eval.md and openloop.png", options.out.display());
        }
        Command::Train(args) => {
            let options = TrainOptions::try_from(args)?;
            let summary = train(&options, stop)?;
            println!(
                "sf-rssm train: step {} in {}, loss {:.3} -> {:.3}, {:.2} updates/s",
                summary.steps,
                options.out.display(),
                summary.first_loss,
                summary.last_loss,
                summary.updates_per_s
            );
        }
        Command::Echo(args) => {
            echo(&args.into(), stop, &mut std::io::stdout().lock())?;
        }
        Command::Record(args) => {
            let summary = record(&RecordOptions::try_from(args)?, stop)?;
            println!(
                "sf-rssm record: {} messages ({} undecodable, {} dropped, {} write errors) in {} files",
                summary.messages,
                summary.undecodable,
                summary.dropped,
                summary.errors,
                summary.files.len()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs a bag tool. Problems with the bags themselves are reported one line each and give exit code 1;
/// errors of the tool (a folder it cannot write) come back as `Err`.
fn bag_command(command: BagCommand) -> Result<ExitCode> {
    match command {
        BagCommand::Info { files, role, json } => {
            let mut failed = 0;
            let found = files.iter().flat_map(|path| match bag_files_of(path) {
                Ok(files) => files.into_iter().map(Ok).collect(),
                Err(e) => vec![Err(e)],
            });
            for file in found {
                match file.and_then(|file| inspect::info(&file, &role)) {
                    Ok(info) if json => println!("{}", serde_json::to_string_pretty(&info)?),
                    Ok(info) => print!("{}", inspect::format_info(&info)),
                    Err(e) => {
                        eprintln!("sf-rssm: error: {e}");
                        failed += 1;
                    }
                }
            }
            if failed > 0 {
                return Ok(ExitCode::FAILURE);
            }
        }
        BagCommand::Check { files, role } => {
            let mut problems = 0;
            for (checked, found) in files.iter().flat_map(|path| inspect::check_path(path, &role)) {
                if found.is_empty() {
                    println!("ok {}", checked.display());
                }
                for line in &found {
                    eprintln!("{line}");
                }
                problems += found.len();
            }
            if problems > 0 {
                return Ok(ExitCode::FAILURE);
            }
        }
        BagCommand::Recover { input, output } if input.is_dir() => {
            let recovered = recover::recover_folder(&input, &output)?;
            for (file, report) in &recovered {
                println!("{}", recovered_line(report, file));
            }
            println!("wrote a rosbag2 metadata.yaml for the {} files in {}", recovered.len(), output.display());
        }
        BagCommand::Recover { input, output } => {
            println!("{}", recovered_line(&recover::recover(&input, &output)?, &output));
        }
        BagCommand::Export { bags, out, role } => {
            let dataset = Dataset::load(&bags, &role, None)?;
            sf_rssm_node::data::npy::export(&dataset, &out)?;
            println!(
                "exported {} steps in {} episodes ({} dropped with missing parts) to {}",
                dataset.len(),
                dataset.stats.episodes,
                dataset.stats.align.dropped_steps,
                out.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// What `bag recover` did to one file.
fn recovered_line(report: &recover::RecoverReport, output: &std::path::Path) -> String {
    let how = match (&report.stopped, report.input_complete) {
        (_, true) => "the input was complete".to_string(),
        (Some(why), false) => format!("the input was cut off ({why}); its last partial chunk is lost"),
        (None, false) => "the input was cut off at a record boundary; nothing was lost".to_string(),
    };
    format!("recovered {} messages on {} channels into {}: {how}", report.messages, report.channels, output.display())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("sf-rssm: cannot install the Ctrl-C handler: {e}");
    }
    match run(cli, &stop) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("sf-rssm: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
