//! The command line end to end, as a process: a carotid evaluation split into shards and merged gives
//! the unsharded run's JSON and table; the episodes an evaluation records export to a LeRobot data set;
//! bad input names itself.

use std::path::Path;
use std::process::{Command, Output};

fn headless(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sonodojo-headless"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = headless(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn result_of(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("carotid.json")).unwrap();
    serde_json::from_str::<serde_json::Value>(&text).unwrap()["result"].clone()
}

#[test]
fn shards_merge_into_the_unsharded_evaluation_and_its_episodes_export_to_lerobot() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).display().to_string();
    let eval = |out: &str, shard: &str, record: bool| {
        let mut args = vec![
            "eval",
            "--task",
            "carotid",
            "--methods",
            "hold",
            "--split",
            "val",
            "--trials",
            "3",
            "--first-subject-seed",
            "11",
            "--max-s",
            "1",
            "--quiet",
            "--shard",
            shard,
            "--out",
            out,
        ];
        if record {
            args.push("--record");
        }
        ok(&args)
    };
    eval(&d("whole"), "0/1", true);
    eval(&d("s0"), "0/2", true);
    eval(&d("s1"), "1/2", true);
    ok(&["merge", &d("s1"), &d("s0"), "--out", &d("merged")]);
    let (whole, merged) = (
        result_of(&dir.path().join("whole")),
        result_of(&dir.path().join("merged")),
    );
    // The same trials and summaries; the plan differs only in where the episodes were recorded
    // (each shard recorded into its own folder).
    assert_eq!(whole["trials"], merged["trials"]);
    assert_eq!(whole["methods"], merged["methods"]);
    assert_eq!(merged["plan"]["record"], serde_json::Value::Null);
    let mut plan = whole["plan"].clone();
    plan["record"] = serde_json::Value::Null;
    assert_eq!(plan, merged["plan"]);
    let table =
        |name: &str| std::fs::read_to_string(dir.path().join(name).join("carotid.md")).unwrap();
    assert_eq!(table("whole"), table("merged"));

    // A shard missing, or a folder that holds no evaluation, is named.
    let out = headless(&["merge", &d("s0"), "--out", &d("bad")]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("1/2 is missing"));
    let out = headless(&["merge", &d("nowhere"), "--out", &d("bad")]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
    let out = headless(&["eval", "--task", "body", "--shard", "0/2"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--task carotid"));

    // The whole run's three episodes as a LeRobot data set.
    let said = ok(&[
        "export",
        "lerobot",
        &format!("{}/episodes", d("whole")),
        "--out",
        &d("lerobot"),
    ]);
    assert!(said.contains("3 episodes"), "{said}");
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("lerobot/meta/info.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(info["total_episodes"], 3);
    assert!(
        dir.path()
            .join("lerobot/data/chunk-000/file-000.parquet")
            .is_file()
    );
    let out = headless(&["export", "lerobot", &d("nowhere"), "--out", &d("x")]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
}
