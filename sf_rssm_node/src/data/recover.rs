//! `sf-rssm bag recover IN OUT`: rewrites a bag that was cut off mid-write into a whole one holding every
//! complete chunk (the recorder closes a chunk at least once a second, so at most about a second is lost). A bag
//! folder is rewritten file by file into a new folder, with a `metadata.yaml` for the recovered files.
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, anyhow, bail};
use mcap::records::Record;

use super::bag::{Bag, bag_files_of};
use super::bag_folder;
use super::writer::write_options;

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecoverReport {
    pub messages: u64,
    pub channels: usize,
    pub metadata: usize,
    /// Whether the input ended in a clean footer (then the output is a plain copy).
    pub input_complete: bool,
    /// Why reading stopped early, if it did.
    pub stopped: Option<String>,
    pub last_log_time: u64,
}

pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport> {
    rewrite(input, output, write_options())
}

/// Recovers every `.mcap` file of the folder `input` (and its subfolders) into the same place under `output`, a
/// folder outside it that holds no bag yet, and writes each output folder's `metadata.yaml`. Returns each
/// output file with its report, in order.
pub fn recover_folder(input: &Path, output: &Path) -> Result<Vec<(PathBuf, RecoverReport)>> {
    let files = bag_files_of(input)?;
    let (inside, outside) = (std::path::absolute(input)?, std::path::absolute(output)?);
    if outside.starts_with(&inside) {
        bail!("recover writes a new bag folder: OUT must lie outside IN");
    }
    let mut folders: BTreeMap<PathBuf, Vec<PathBuf>> = BTreeMap::new();
    let mut reports = Vec::new();
    for file in files {
        let target = output.join(file.strip_prefix(input).expect("a file of the folder"));
        let folder = target.parent().expect("a file in a folder").to_path_buf();
        if !folders.contains_key(&folder) {
            bag_folder::ensure_fresh(&folder)?;
            std::fs::create_dir_all(&folder).with_context(|| format!("creating {}", folder.display()))?;
        }
        reports.push((target.clone(), recover(&file, &target)?));
        folders.entry(folder).or_default().push(target);
    }
    for (folder, files) in &folders {
        bag_folder::describe(folder, files)?;
    }
    Ok(reports)
}

/// Copies every complete record of `input` into a new bag written with `options` (what `recover` does with the
/// recorder's own settings; the fuzz tests write an uncompressed copy of a recording with it).
pub fn rewrite(input: &Path, output: &Path, options: mcap::WriteOptions) -> Result<RecoverReport> {
    if input.canonicalize().ok().is_some_and(|i| output.canonicalize().ok() == Some(i)) {
        bail!("recover writes a new file: OUT must differ from IN");
    }
    let bag = Bag::open(input)?;
    let mut report = RecoverReport { input_complete: bag.is_complete(), ..Default::default() };
    let file = std::fs::File::create(output).with_context(|| format!("creating {}", output.display()))?;
    let mut writer = options.create(BufWriter::new(file)).map_err(|e| anyhow!("{}: {e}", output.display()))?;
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, u16> = HashMap::new();
    for record in bag.records()? {
        let record = match record {
            Ok(record) => record,
            Err(e) => {
                report.stopped = Some(e.to_string());
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                let id =
                    writer.add_schema(&header.name, &header.encoding, &data).map_err(|e| anyhow!("schema: {e}"))?;
                schemas.insert(header.id, id);
            }
            Record::Channel(ch) => {
                let schema =
                    *schemas.get(&ch.schema_id).ok_or_else(|| anyhow!("channel {} before its schema", ch.topic))?;
                let id = writer
                    .add_channel(schema, &ch.topic, &ch.message_encoding, &ch.metadata)
                    .map_err(|e| anyhow!("channel: {e}"))?;
                channels.insert(ch.id, id);
            }
            Record::Message { mut header, data } => {
                let Some(&id) = channels.get(&header.channel_id) else { continue };
                header.channel_id = id;
                writer.write_to_known_channel(&header, &data).map_err(|e| anyhow!("message: {e}"))?;
                report.messages += 1;
                report.last_log_time = report.last_log_time.max(header.log_time);
            }
            Record::Metadata(m) => {
                writer.write_metadata(&m).map_err(|e| anyhow!("metadata: {e}"))?;
                report.metadata += 1;
            }
            Record::DataEnd(_) => break,
            _ => {}
        }
    }
    report.channels = channels.len();
    writer.finish().map_err(|e| anyhow!("{}: finish: {e}", output.display()))?;
    writer.into_inner().into_inner().map_err(|e| anyhow!("{}: {}", output.display(), e.error()))?.sync_all()?;
    Ok(report)
}
