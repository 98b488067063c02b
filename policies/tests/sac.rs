//! SAC on a toy plane search (no simulation): the state is a 2-D position, the action a step of up to
//! 0.15 in each axis, the plane a disc of radius 0.1 at (0.5, -0.3); the reward is 1 on reaching it
//! (the episode ends) and otherwise the approach made (the shaping term's role in eq. 10); paths of 11
//! steps, as the paper's.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_policies::sac::{ReplayBuffer, Sac, SacConfig, Transition};

const TARGET: [f32; 2] = [0.5, -0.3];
const RADIUS: f32 = 0.1;
const STEP: f32 = 0.15;
const PATH: usize = 11;

fn distance(s: &[f32]) -> f32 {
    (s[0] - TARGET[0]).hypot(s[1] - TARGET[1])
}

/// One step: the next state, the reward, and whether the plane was reached.
fn step(s: &[f32], a: &[f32]) -> ([f32; 2], f64, bool) {
    let next = [
        (s[0] + STEP * a[0]).clamp(-1.0, 1.0),
        (s[1] + STEP * a[1]).clamp(-1.0, 1.0),
    ];
    if distance(&next) < RADIUS {
        (next, 1.0, true)
    } else {
        (next, f64::from(distance(s) - distance(&next)), false)
    }
}

/// The mean return and the share of paths that reach the plane, from 20 fixed starts, acting on the
/// mean.
fn evaluate(sac: &Sac) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (mut total, mut reached) = (0.0, 0);
    for _ in 0..20 {
        let mut s = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        for _ in 0..PATH {
            let (next, r, done) = step(&s, &sac.act(&s, None));
            total += r;
            s = next;
            if done {
                reached += 1;
                break;
            }
        }
    }
    (total / 20.0, f64::from(reached) / 20.0)
}

#[test]
fn a_tiny_sac_run_learns_to_reach_the_plane_and_repeats_for_a_seed() {
    let run = |seed: u64| {
        let config = SacConfig::new(2, 2)
            .with_hidden(64)
            .with_batch(64)
            .with_actor_lr(1e-3)
            .with_critic_lr(1e-3)
            .with_alpha_lr(1e-3);
        let mut sac = Sac::new(config, seed);
        let before = evaluate(&sac);
        let mut buffer = ReplayBuffer::new(2, 2, 10_000);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut s = [0.0f32; 2];
        let mut t = PATH;
        let mut last = None;
        for i in 0..1200 {
            if t == PATH {
                s = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
                t = 0;
            }
            let a: Vec<f32> = if i < 200 {
                vec![rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
            } else {
                sac.act(&s, Some(&mut rng))
            };
            let (next, reward, done) = step(&s, &a);
            buffer.push(&Transition {
                state: &s,
                action: &a,
                reward,
                next_state: &next,
                done,
            });
            s = next;
            t = if done { PATH } else { t + 1 };
            if i >= 200 {
                last = Some(sac.update(&buffer, &mut rng));
            }
        }
        (
            before,
            evaluate(&sac),
            last.unwrap(),
            sac.act(&[0.1, 0.2], None),
        )
    };
    let (before, after, log, probe) = run(5);
    eprintln!("before {before:?}, after {after:?}, last update {log:?}");
    assert!(after.0 > before.0 + 0.3, "return {before:?} -> {after:?}");
    assert!(after.1 >= 0.7, "reached {} of the paths", after.1);
    // The temperature moved from its start, and the losses are numbers.
    assert!(
        (log.alpha - 1.0).abs() > 0.05 && log.critic_loss.is_finite(),
        "{log:?}"
    );
    let (_, again, _, probe_again) = run(5);
    assert_eq!(
        (after, probe),
        (again, probe_again),
        "the run repeats for its seed"
    );
}

/// A plane policy saved with its manifest as `train sac` writes them.
fn save_policy(dir: &std::path::Path, plane: u8, sac: &Sac) -> std::path::PathBuf {
    use sono_policies::manifest::Manifest;
    let weights = dir.join(format!("{}.bpk", sono_policies::sac::plane_model(plane)));
    sac.save_actor(&weights).unwrap();
    Manifest {
        params: sac.actor_params(),
        ..Manifest::untrained(
            sono_policies::sac::plane_model(plane),
            serde_json::to_value(&sac.config).unwrap(),
        )
    }
    .save(&Manifest::path_for(&weights))
    .unwrap();
    weights
}

#[test]
fn a_plane_policy_loads_through_its_manifest_and_bad_files_say_which() {
    use sono_policies::sac::load_policy;
    let dir = tempfile::tempdir().unwrap();
    let config = SacConfig::new(2, 2).with_hidden(16);
    let sac = Sac::new(config.clone(), 4);
    let weights = save_policy(dir.path(), 3, &sac);
    let loaded = load_policy(&weights, 3).unwrap();
    let s = [0.3, -0.2];
    assert_eq!(loaded.act(&s, None), sac.act(&s, None), "the same actor");
    // Another plane's manifest.
    let e = load_policy(&weights, 4).unwrap_err().to_string();
    assert!(
        e.contains("sac_plane3.json") && e.contains("sac_plane4"),
        "{e}"
    );
    // Weights that are not an actor of the manifest's configuration.
    std::fs::write(&weights, b"not weights").unwrap();
    let e = load_policy(&weights, 3).unwrap_err().to_string();
    assert!(e.contains(&weights.display().to_string()), "{e}");
    // A manifest that does not fit the weights' shape.
    let other = Sac::new(SacConfig::new(2, 2).with_hidden(8), 4);
    let w = save_policy(dir.path(), 5, &other);
    let mut manifest = sono_policies::manifest::Manifest::load(&w.with_extension("json")).unwrap();
    manifest.config = serde_json::to_value(&config).unwrap();
    manifest.save(&w.with_extension("json")).unwrap();
    let e = load_policy(&w, 5).unwrap_err().to_string();
    assert!(e.contains(&w.display().to_string()), "{e}");
    // No manifest beside the weights.
    std::fs::remove_file(w.with_extension("json")).unwrap();
    let e = load_policy(&w, 5).unwrap_err().to_string();
    assert!(e.contains("sac_plane5.json"), "{e}");
}
