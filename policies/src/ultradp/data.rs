//! Demonstrations as the chunk models train on them: per episode, each decision's step features
//! ([`super::features::step_features`], the frozen encoder's features computed once) and the action
//! taken; a window is `history` steps up to a decision and the `horizon` actions from it. At an
//! episode's edges the first step repeats backwards and the last action forwards (as Chi et al. pad).

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::features::{ACTION_DIM, Inputs, Normaliser, STEP_FEATURES};

/// One episode's decisions.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeChunks {
    /// The episode's file name (for errors and the split).
    pub name: String,
    /// `steps x STEP_FEATURES`, row-major.
    pub features: Vec<f32>,
    /// `steps x ACTION_DIM`, row-major.
    pub actions: Vec<f32>,
}

impl EpisodeChunks {
    pub fn steps(&self) -> usize {
        self.actions.len() / ACTION_DIM
    }

    pub fn step(&self, t: usize) -> &[f32] {
        &self.features[t * STEP_FEATURES..(t + 1) * STEP_FEATURES]
    }

    pub fn action(&self, t: usize) -> &[f32] {
        &self.actions[t * ACTION_DIM..(t + 1) * ACTION_DIM]
    }

    /// Appends one decision.
    pub fn push(&mut self, features: &[f32], action: &[f32]) {
        assert_eq!(features.len(), STEP_FEATURES, "step features");
        assert_eq!(action.len(), ACTION_DIM, "action");
        self.features.extend_from_slice(features);
        self.actions.extend_from_slice(action);
    }
}

/// A set of episodes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ChunkSet {
    pub episodes: Vec<EpisodeChunks>,
}

/// Window lengths.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowShape {
    pub history: usize,
    pub horizon: usize,
}

impl ChunkSet {
    /// Every decision, as (episode, step).
    pub fn windows(&self) -> Vec<(usize, usize)> {
        self.episodes
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| (0..ep.steps()).map(move |t| (e, t)))
            .collect()
    }

    pub fn decisions(&self) -> usize {
        self.episodes.iter().map(EpisodeChunks::steps).sum()
    }

    /// The normalisation fitted on this set.
    pub fn normaliser(&self) -> Normaliser {
        Normaliser::fit(
            self.episodes
                .iter()
                .flat_map(|e| (0..e.steps()).map(move |t| e.step(t))),
            self.episodes
                .iter()
                .flat_map(|e| (0..e.steps()).map(move |t| e.action(t))),
        )
    }

    /// The conditioning of one window: `history` normalised steps ending at `t`, oldest first.
    pub fn condition(
        &self,
        (e, t): (usize, usize),
        shape: WindowShape,
        norm: &Normaliser,
        inputs: &Inputs,
    ) -> Vec<f32> {
        let ep = &self.episodes[e];
        (0..shape.history)
            .flat_map(|h| {
                let back = shape.history - 1 - h;
                norm.observation(ep.step(t.saturating_sub(back)), inputs)
            })
            .collect()
    }

    /// The normalised chunk of one window, `[ACTION_DIM][horizon]` (action-major, as the U-Net reads
    /// it: one row per action value, one column per time).
    pub fn chunk(&self, (e, t): (usize, usize), shape: WindowShape, norm: &Normaliser) -> Vec<f32> {
        let ep = &self.episodes[e];
        let last = ep.steps() - 1;
        let actions: Vec<Vec<f32>> = (0..shape.horizon)
            .map(|k| norm.action(ep.action((t + k).min(last))))
            .collect();
        let mut out = vec![0.0; ACTION_DIM * shape.horizon];
        for (k, a) in actions.iter().enumerate() {
            for (d, x) in a.iter().enumerate() {
                out[d * shape.horizon + k] = *x;
            }
        }
        out
    }

    /// A batch: conditions `[B, history * STEP_FEATURES]` and chunks `[B, ACTION_DIM, horizon]`.
    pub fn batch(
        &self,
        windows: &[(usize, usize)],
        shape: WindowShape,
        norm: &Normaliser,
        inputs: &Inputs,
        device: &Device,
    ) -> (Tensor<2>, Tensor<3>) {
        let b = windows.len();
        let cond: Vec<f32> = windows
            .iter()
            .flat_map(|w| self.condition(*w, shape, norm, inputs))
            .collect();
        let chunks: Vec<f32> = windows
            .iter()
            .flat_map(|w| self.chunk(*w, shape, norm))
            .collect();
        (
            Tensor::from_data(
                TensorData::new(cond, [b, shape.history * STEP_FEATURES]),
                device,
            ),
            Tensor::from_data(
                TensorData::new(chunks, [b, ACTION_DIM, shape.horizon]),
                device,
            ),
        )
    }

    /// Writes the set: a JSON header line (names and step counts), then every episode's features
    /// and actions as little-endian f32 (to a temporary file first, then renamed).
    pub fn save(&self, path: &std::path::Path) -> Result<(), crate::PolicyError> {
        let err = |e: std::io::Error| crate::PolicyError::Checkpoint {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        let header = SetHeader {
            step_features: STEP_FEATURES,
            action_dim: ACTION_DIM,
            episodes: self
                .episodes
                .iter()
                .map(|e| (e.name.clone(), e.steps()))
                .collect(),
        };
        let mut bytes = serde_json::to_vec(&header).map_err(|e| err(e.into()))?;
        bytes.push(b'\n');
        for e in &self.episodes {
            bytes.extend(
                e.features
                    .iter()
                    .chain(&e.actions)
                    .flat_map(|x| x.to_le_bytes()),
            );
        }
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, bytes).map_err(err)?;
        std::fs::rename(&tmp, path).map_err(err)
    }

    /// Reads what [`ChunkSet::save`] wrote; a file of another layout or cut short is an error naming it.
    pub fn load(path: &std::path::Path) -> Result<Self, crate::PolicyError> {
        let err =
            |reason: String| crate::PolicyError::Data(format!("{}: {reason}", path.display()));
        let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
        let newline = bytes
            .iter()
            .position(|b| *b == b'\n')
            .ok_or_else(|| err("no header line".into()))?;
        let header: SetHeader =
            serde_json::from_slice(&bytes[..newline]).map_err(|e| err(e.to_string()))?;
        if header.step_features != STEP_FEATURES || header.action_dim != ACTION_DIM {
            return Err(err(format!(
                "{} features and {} action values a step, this code has {STEP_FEATURES} and {ACTION_DIM}",
                header.step_features, header.action_dim
            )));
        }
        let mut values = bytes[newline + 1..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        let expected: usize = header
            .episodes
            .iter()
            .map(|(_, n)| n * (STEP_FEATURES + ACTION_DIM))
            .sum();
        if bytes.len() - newline - 1 != 4 * expected {
            return Err(err(format!(
                "{} bytes of values, the header describes {}",
                bytes.len() - newline - 1,
                4 * expected
            )));
        }
        let episodes = header
            .episodes
            .into_iter()
            .map(|(name, n)| EpisodeChunks {
                name,
                features: values.by_ref().take(n * STEP_FEATURES).collect(),
                actions: values.by_ref().take(n * ACTION_DIM).collect(),
            })
            .collect();
        Ok(Self { episodes })
    }

    /// FNV-1a of the set's values (the manifest's data hash).
    pub fn fingerprint(&self) -> u64 {
        let mut parts: Vec<Vec<u8>> = Vec::new();
        for e in &self.episodes {
            parts.push(e.name.as_bytes().to_vec());
            parts.push(e.features.iter().flat_map(|x| x.to_le_bytes()).collect());
            parts.push(e.actions.iter().flat_map(|x| x.to_le_bytes()).collect());
        }
        let refs: Vec<&[u8]> = parts.iter().map(Vec::as_slice).collect();
        crate::manifest::fingerprint(&refs)
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SetHeader {
    step_features: usize,
    action_dim: usize,
    episodes: Vec<(String, usize)>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(steps: usize) -> EpisodeChunks {
        let mut e = EpisodeChunks {
            name: "e".into(),
            ..Default::default()
        };
        for t in 0..steps {
            let f = vec![t as f32; STEP_FEATURES];
            let mut a = [0.0f32; ACTION_DIM];
            a[0] = t as f32;
            e.push(&f, &a);
        }
        e
    }

    #[test]
    fn windows_pad_at_the_episode_edges() {
        let set = ChunkSet {
            episodes: vec![episode(3), episode(4)],
        };
        assert_eq!(set.windows().len(), 7);
        let norm = Normaliser {
            observation_mean: vec![0.0; STEP_FEATURES],
            observation_std: vec![1.0; STEP_FEATURES],
            action_mid: vec![0.0; ACTION_DIM],
            action_half_range: vec![1.0; ACTION_DIM],
        };
        let shape = WindowShape {
            history: 2,
            horizon: 4,
        };
        // The first decision's history repeats its step.
        let c = set.condition((0, 0), shape, &norm, &Inputs::ALL);
        assert_eq!((c[0], c[STEP_FEATURES]), (0.0, 0.0));
        let c = set.condition((1, 2), shape, &norm, &Inputs::ALL);
        assert_eq!((c[0], c[STEP_FEATURES]), (1.0, 2.0));
        // The chunk past the end repeats the last action; row 0 is the first action value.
        let k = set.chunk((0, 1), shape, &norm);
        assert_eq!(&k[..4], &[1.0, 2.0, 2.0, 2.0]);
        let (cond, chunks) = set.batch(
            &[(0, 1), (1, 3)],
            shape,
            &norm,
            &Inputs::ALL,
            &Device::flex(),
        );
        assert_eq!(cond.dims(), [2, 2 * STEP_FEATURES]);
        assert_eq!(chunks.dims(), [2, ACTION_DIM, 4]);
    }

    #[test]
    fn a_saved_set_reads_back_and_a_cut_one_is_refused_by_name() {
        let set = ChunkSet {
            episodes: vec![episode(3), episode(2)],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("set.bin");
        set.save(&path).unwrap();
        assert_eq!(ChunkSet::load(&path).unwrap(), set);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        let e = ChunkSet::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("set.bin") && e.contains("bytes of values"),
            "{e}"
        );
    }
}
