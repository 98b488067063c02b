//! Recorded demonstrations as the chunk models' training data (`sono_policies::ultradp::data`): each
//! episode's decisions rebuilt as the observations a live policy had (`sono_record::loader`), turned
//! into step features by the same function the policy uses at run time, with the frozen landmark
//! encoder's features of every frame computed once, in batches. Only successful demonstrations are
//! used (a failed or unfinished one is listed as skipped, not learned from).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use sono_policies::encoder::Detector;
use sono_policies::ultradp::data::{ChunkSet, EpisodeChunks};
use sono_policies::ultradp::features::{action_vector, step_features};
use sono_record::loader::episode_steps;
use sono_record::prelude::Episode;

use crate::shard::{Shard, check_complete};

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
    each: impl FnMut(&Path),
) -> Result<ChunkSummary> {
    let (set, prepared) = demo_chunks_shard(paths, Shard::WHOLE, detector, each)?;
    Ok(ChunkSummary {
        set,
        skipped: prepared
            .skipped
            .into_iter()
            .map(|(_, path, why)| (path, why))
            .collect(),
    })
}

/// What a shard of the data preparation holds beside its [`ChunkSet`] (`train ultradp --shard I/N`
/// saves both; the unsharded run [`assemble`]s the shards').
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PreparedShard {
    pub shard: Shard,
    /// Files of the whole preparation (every shard's).
    pub files: usize,
    /// Each of the set's episodes' position among the files, in the set's order.
    pub keys: Vec<u64>,
    /// Files left out (position, path, why).
    pub skipped: Vec<(u64, PathBuf, String)>,
}

/// The training data of shard `shard` of `paths` (file `k` is shard `k % N`'s): the set, and each
/// episode's position.
pub fn demo_chunks_shard(
    paths: &[PathBuf],
    shard: Shard,
    detector: &Detector,
    mut each: impl FnMut(&Path),
) -> Result<(ChunkSet, PreparedShard)> {
    let mut set = ChunkSet::default();
    let mut prepared = PreparedShard {
        shard,
        files: paths.len(),
        ..PreparedShard::default()
    };
    for (k, path) in paths.iter().enumerate() {
        let k = k as u64;
        if !shard.holds(k) {
            continue;
        }
        match episode_chunks(path, detector)? {
            Ok(chunks) => {
                set.episodes.push(chunks);
                prepared.keys.push(k);
            }
            Err(why) => prepared.skipped.push((k, path.clone(), why)),
        }
        each(path);
    }
    Ok((set, prepared))
}

/// The shards of one preparation (each of one count once, in any order) as the unsharded
/// preparation's summary: the episodes in the files' order.
pub fn assemble(parts: Vec<(ChunkSet, PreparedShard)>) -> Result<ChunkSummary> {
    let shards: Vec<Shard> = parts.iter().map(|(_, p)| p.shard).collect();
    check_complete(&shards).map_err(|e| anyhow::anyhow!("cannot assemble the shards: {e}"))?;
    let files = parts.first().map_or(0, |(_, p)| p.files);
    let mut episodes = Vec::new();
    let mut skipped = Vec::new();
    for (set, p) in parts {
        if p.files != files {
            anyhow::bail!(
                "cannot assemble the shards: shard {} prepared {} files, another {files}",
                p.shard,
                p.files
            );
        }
        if set.episodes.len() != p.keys.len() {
            anyhow::bail!(
                "cannot assemble the shards: shard {} holds {} episodes and lists {}",
                p.shard,
                set.episodes.len(),
                p.keys.len()
            );
        }
        episodes.extend(p.keys.into_iter().zip(set.episodes));
        skipped.extend(p.skipped);
    }
    episodes.sort_by_key(|(k, _)| *k);
    skipped.sort_by_key(|(k, _, _)| *k);
    Ok(ChunkSummary {
        set: ChunkSet {
            episodes: episodes.into_iter().map(|(_, e)| e).collect(),
        },
        skipped: skipped.into_iter().map(|(_, p, why)| (p, why)).collect(),
    })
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

#[cfg(test)]
mod tests {
    use super::*;
    use sono_policies::ultradp::features::{ACTION_DIM, STEP_FEATURES};

    /// An episode of `steps` decisions whose values say which file it is.
    fn episode(k: u64, steps: usize) -> EpisodeChunks {
        let mut e = EpisodeChunks {
            name: format!("demo-{k}.mcap"),
            ..EpisodeChunks::default()
        };
        for t in 0..steps {
            let v = (k * 100 + t as u64) as f32;
            e.push(&[v; STEP_FEATURES], &[v; ACTION_DIM]);
        }
        e
    }

    #[test]
    fn shards_of_a_preparation_assemble_into_the_files_order() {
        // Seven files; 2 and 5 are left out (a failed demonstration, say).
        let skipped = [2u64, 5];
        let part = |shard: Shard| {
            let mut set = ChunkSet::default();
            let mut p = PreparedShard {
                shard,
                files: 7,
                ..PreparedShard::default()
            };
            for k in (0..7).filter(|k| shard.holds(*k)) {
                if skipped.contains(&k) {
                    p.skipped
                        .push((k, format!("demo-{k}.mcap").into(), "failed".into()));
                } else {
                    set.episodes.push(episode(k, 1 + k as usize));
                    p.keys.push(k);
                }
            }
            (set, p)
        };
        let whole = assemble(vec![part(Shard::WHOLE)]).unwrap();
        let names: Vec<&str> = whole.set.episodes.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "demo-0.mcap",
                "demo-1.mcap",
                "demo-3.mcap",
                "demo-4.mcap",
                "demo-6.mcap"
            ]
        );
        let three: Vec<_> = Shard::all(3).collect();
        let merged = assemble(vec![part(three[2]), part(three[0]), part(three[1])]).unwrap();
        assert_eq!(merged, whole);
        assert_eq!(merged.skipped.len(), 2);

        // A missing shard, or one of another preparation, is refused.
        let err = assemble(vec![part(three[0]), part(three[1])]).unwrap_err();
        assert!(err.to_string().contains("2/3 is missing"), "{err}");
        let mut other = part(three[1]);
        other.1.files = 8;
        let err = assemble(vec![part(three[0]), other, part(three[2])]).unwrap_err();
        assert!(err.to_string().contains("8 files"), "{err}");
    }
}
