//! Same seed, same run, to the bit; another seed, another run. If this fails after an intended change to
//! the physics, nothing needs updating here: the test compares two runs of the same build.

use sono_tests::default_scenario;
use sonodojo_headless::scan::{ScanOptions, run_scan};

#[test]
fn same_seed_gives_a_bit_identical_trace_and_another_seed_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let run = |seed: u64, name: &str| {
        let mut scenario = default_scenario(1.0);
        scenario.seed = seed;
        let out = dir.path().join(name);
        let summary = run_scan(
            &scenario,
            &ScanOptions {
                out_dir: Some(out.clone()),
                progress: false,
                ..ScanOptions::default()
            },
        )
        .unwrap();
        (summary, std::fs::read(out.join("trace.csv")).unwrap())
    };
    let (a, trace_a) = run(7, "a");
    let (b, trace_b) = run(7, "b");
    let (c, trace_c) = run(8, "c");
    assert_eq!(
        a.state_hash, b.state_hash,
        "two runs with seed 7 differ in their state bits"
    );
    assert!(
        trace_a == trace_b,
        "two runs with seed 7 wrote different traces"
    );
    assert_eq!(a.steps, b.steps);
    assert_ne!(
        a.state_hash, c.state_hash,
        "seeds 7 and 8 gave the same state bits"
    );
    assert!(trace_a != trace_c, "seeds 7 and 8 wrote the same trace");
    assert!(trace_a.len() > 10_000, "trace has rows");
}
