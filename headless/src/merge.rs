//! `merge`: the outputs of a sharded run put together, each kind as its unsharded run writes it.
//! What a folder holds says its kind; folders of different kinds are refused.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

/// What a shard's output folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// `eval --task carotid|liver --shard I/N`: TASK.json.
    Evaluation(&'static str),
    /// `export lerobot --shard I/N`: a data set with its provenance.
    Dataset,
    /// `collect --shard I/N`: collect-shard-I-of-N.json beside the episodes.
    Collection,
}

impl std::fmt::Display for Kind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Kind::Evaluation(task) => write!(f, "`eval --task {task}` output"),
            Kind::Dataset => write!(f, "`export lerobot` data set"),
            Kind::Collection => write!(f, "`collect` folder"),
        }
    }
}

/// The kind of `dir`'s output, or why it has none.
fn kind_of(dir: &Path) -> Result<Kind> {
    let mut kinds = Vec::new();
    for task in ["carotid", "liver"] {
        if dir.join(format!("{task}.json")).is_file() {
            kinds.push(Kind::Evaluation(task));
        }
    }
    if dir.join(sono_scan::lerobot::PROVENANCE_PATH).is_file() {
        kinds.push(Kind::Dataset);
    }
    let collected = std::fs::read_dir(dir).is_ok_and(|d| {
        d.filter_map(|e| e.ok()).any(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.starts_with("collect-shard-") && name.ends_with(".json")
        })
    });
    if collected {
        kinds.push(Kind::Collection);
    }
    match kinds.as_slice() {
        [one] => Ok(*one),
        [] if !dir.is_dir() => bail!("{}: no such folder", dir.display()),
        [] => bail!(
            "{}: no sharded output in it (carotid.json or liver.json of `eval --shard`, \
             meta/sonodojo.json of `export lerobot --shard`, collect-shard-I-of-N.json of \
             `collect --shard`)",
            dir.display()
        ),
        many => bail!(
            "{}: holds the outputs of {} runs ({}); give each run's folders alone",
            dir.display(),
            many.len(),
            many.iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

pub fn run(shards: &[PathBuf], out: Option<PathBuf>, command_line: &str) -> Result<()> {
    let kinds: Vec<Kind> = shards.iter().map(|d| kind_of(d)).collect::<Result<_>>()?;
    let kind = kinds[0];
    if let Some(i) = kinds.iter().position(|k| *k != kind) {
        bail!(
            "{} is a {kind} and {} a {}: a merge takes the shards of one run",
            shards[0].display(),
            shards[i].display(),
            kinds[i]
        );
    }
    match kind {
        Kind::Evaluation(task) => {
            let out = out.unwrap_or_else(|| PathBuf::from("out/eval"));
            crate::eval::merge(&out, task, shards, command_line, None)
        }
        Kind::Dataset => {
            let out = out.unwrap_or_else(|| PathBuf::from("out/lerobot"));
            println!("{}", sono_scan::lerobot::merge(shards, &out)?);
            Ok(())
        }
        Kind::Collection => {
            let [dir] = shards else {
                bail!(
                    "a collection's shards write into one folder: give that folder alone, not {}",
                    shards.len()
                );
            };
            if out.as_ref().is_some_and(|o| o != dir) {
                bail!(
                    "--out: a collection's summary goes into its folder {}",
                    dir.display()
                );
            }
            let outcomes = sono_scan::collect::merge_collection(dir)?;
            println!(
                "wrote {} ({} episodes)",
                dir.join("collect.json").display(),
                outcomes.len()
            );
            Ok(())
        }
    }
}
