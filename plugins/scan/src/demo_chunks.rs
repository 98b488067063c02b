//! Recorded demonstrations as the chunk models' training data (`sono_policies::ultradp::data`): each
//! episode's decisions rebuilt as the observations a live policy had (`sono_record::loader`), turned
//! into step features by the same function the policy uses at run time, with the frozen landmark
//! encoder's features of every frame computed once, in batches. Only successful demonstrations are
//! used (a failed or unfinished one is listed as skipped, not learned from).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use sono_policies::encoder::Detector;
use sono_policies::ultradp::data::{ChunkSet, EpisodeChunks};
use sono_policies::ultradp::features::{action_vector, step_features};
use sono_record::loader::episode_steps;
use sono_record::prelude::Episode;

/// What [`demo_chunks`] made of the episodes it was given.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChunkSummary {
    pub set: ChunkSet,
    /// Episodes left out, with why.
    pub skipped: Vec<(PathBuf, String)>,
}

/// Every `*.mcap` in each of `dirs`, sorted by name within each.
pub fn episode_files(dirs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for dir in dirs {
        out.extend(sono_record::reader::episode_paths(dir)?);
    }
    Ok(out)
}

/// The training data of the successful demonstrations among `paths`; `each` is called after every
/// file.
pub fn demo_chunks(
    paths: &[PathBuf],
    detector: &Detector,
    mut each: impl FnMut(&Path),
) -> Result<ChunkSummary> {
    let mut summary = ChunkSummary::default();
    for path in paths {
        match episode_chunks(path, detector)? {
            Ok(chunks) => summary.set.episodes.push(chunks),
            Err(why) => summary.skipped.push((path.clone(), why)),
        }
        each(path);
    }
    Ok(summary)
}

/// One episode's decisions, or why it is left out (an unreadable file is an error).
fn episode_chunks(path: &Path, detector: &Detector) -> Result<Result<EpisodeChunks, String>> {
    let episode = Episode::open(path)?;
    match &episode.result {
        Some(r) if r.success => {}
        Some(r) => return Ok(Err(format!("a failed demonstration ({})", r.notes))),
        None => return Ok(Err("no result record (cut short)".into())),
    }
    let steps = episode_steps(&episode)
        .with_context(|| format!("{}: observations", path.display()))?
        .steps;
    let Some(first) = steps.first() else {
        return Ok(Err("no decisions".into()));
    };
    let world_from_start = first.observation.sensed.world_from_probe;
    // The encoder's features of every distinct frame, in batches.
    let mut frames = BTreeMap::new();
    for s in &steps {
        if let Some(us) = &s.observation.ultrasound {
            frames.entry(us.index).or_insert_with(|| us.clone());
        }
    }
    let frames: Vec<_> = frames.into_values().collect();
    let mut features = BTreeMap::new();
    for part in frames.chunks(64) {
        let batch: Vec<(&[u8], usize, usize)> = part
            .iter()
            .map(|f| (f.pixels.as_slice(), f.width, f.height))
            .collect();
        for (f, (_, v)) in part.iter().zip(detector.detect_batch(&batch)) {
            features.insert(f.index, v);
        }
    }
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let mut chunks = EpisodeChunks {
        name,
        ..EpisodeChunks::default()
    };
    for s in &steps {
        let us = s
            .observation
            .ultrasound
            .as_ref()
            .and_then(|u| features.get(&u.index))
            .map(Vec::as_slice);
        let f = step_features(&s.observation, us, &world_from_start);
        chunks.push(&f, &action_vector(&s.action));
    }
    Ok(Ok(chunks))
}
