//! The command line end to end, as a process: a carotid evaluation split into shards and merged, or
//! run as `--jobs 2` processes, gives the unsharded run's JSON and table; the episodes an evaluation
//! records export to a LeRobot data set, sharded and merged or with `--jobs 2` byte for byte the
//! same; bad input names itself.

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
    // The 3-trial `hold` evaluation, recorded, with `extra` options.
    let eval = |out: &str, extra: &[&str]| {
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
            "--record",
            "--out",
            out,
        ];
        args.extend(extra);
        ok(&args)
    };
    eval(&d("whole"), &[]);
    eval(&d("s0"), &["--shard", "0/2"]);
    eval(&d("s1"), &["--shard", "1/2"]);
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

    // `--jobs 2`: two processes of shards, merged; the same run, its episodes in its folder.
    let jobs_out = d("jobs");
    eval(&jobs_out, &["--jobs", "2"]);
    let jobs = result_of(&dir.path().join("jobs"));
    assert_eq!(whole["trials"], jobs["trials"]);
    let mut plan = whole["plan"].clone();
    plan["record"] = format!("{jobs_out}/episodes").into();
    assert_eq!(plan, jobs["plan"]);
    assert_eq!(table("whole"), table("jobs"));
    let names = |p: &str| {
        let mut v: Vec<_> = std::fs::read_dir(dir.path().join(p))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    assert_eq!(names("jobs/episodes"), names("whole/episodes"));
    assert!(
        !dir.path().join("jobs.jobs").exists(),
        "the shards' folder is left"
    );

    // The liver protocol's sweep too: two subjects, 1 s driven each, whole and in two processes.
    let liver = |out: &str, jobs: &str| {
        ok(&[
            "eval",
            "--task",
            "liver",
            "--split",
            "val",
            "--trials",
            "2",
            "--max-s",
            "1",
            "--conditions",
            "full",
            "--quiet",
            "--jobs",
            jobs,
            "--out",
            out,
        ])
    };
    liver(&d("liver-whole"), "1");
    liver(&d("liver-jobs"), "2");
    let liver_result = |name: &str| {
        let text = std::fs::read_to_string(dir.path().join(name).join("liver.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["result"].clone()
    };
    assert_eq!(liver_result("liver-whole"), liver_result("liver-jobs"));
    assert_eq!(
        liver_result("liver-jobs")["trials"]
            .as_array()
            .unwrap()
            .len(),
        2
    );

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
    // Shards of the export, merged, and `--jobs 2`: the same data set, byte for byte.
    let episodes = format!("{}/episodes", d("whole"));
    for s in ["0/2", "1/2"] {
        let name = d(&format!("lerobot-{}", &s[..1]));
        ok(&["export", "lerobot", &episodes, "--shard", s, "--out", &name]);
    }
    ok(&[
        "merge",
        &d("lerobot-1"),
        &d("lerobot-0"),
        "--out",
        &d("lerobot-merged"),
    ]);
    ok(&[
        "export",
        "lerobot",
        &episodes,
        "--jobs",
        "2",
        "--out",
        &d("lerobot-jobs"),
    ]);
    let data = |name: &str| {
        std::fs::read(
            dir.path()
                .join(name)
                .join("data/chunk-000/file-000.parquet"),
        )
        .unwrap()
    };
    assert!(data("lerobot") == data("lerobot-merged"));
    assert!(data("lerobot") == data("lerobot-jobs"));
    // Shards of different runs are refused, naming both.
    let out = headless(&["merge", &d("lerobot-0"), &d("s1")]);
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("lerobot-0") && said.contains("s1"), "{said}");

    let out = headless(&["export", "lerobot", &d("nowhere"), "--out", &d("x")]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
}

#[test]
fn an_exercise_runs_headless_into_a_history_that_report_prints() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).display().to_string();
    let history = d("trainees");
    for decider in ["pressing", "scripted"] {
        let said = ok(&[
            "exercise",
            "liver-2-breathing",
            "--decider",
            decider,
            "--trainee",
            "ana",
            "--history",
            &history,
            "--out",
            &d(decider),
        ]);
        let verdict = if decider == "scripted" {
            "PASSED"
        } else {
            "NOT PASSED"
        };
        assert!(said.contains(&format!("\n{verdict}: score")), "{said}");
        assert!(dir.path().join(decider).join("debrief.html").is_file());
    }
    // A recorded attempt judged again (as a teleoperation session's is): the same assessment.
    let attempt = dir.path().join("scripted/attempt.mcap");
    let said = ok(&[
        "assess",
        &attempt.display().to_string(),
        "--exercise",
        "liver-2-breathing",
        "--trainee",
        "ana",
        "--history",
        &history,
        "--out",
        &d("again"),
    ]);
    assert!(said.contains("PASSED: score"), "{said}");
    let assessment = |name: &str| {
        let text = std::fs::read_to_string(dir.path().join(name).join("assessment.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["assessment"].clone()
    };
    assert_eq!(assessment("scripted"), assessment("again"));
    let out = headless(&[
        "assess",
        &attempt.display().to_string(),
        "--exercise",
        "carotid-1-normal",
    ]);
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("attempt.mcap") && said.contains("a liver episode"),
        "{said}"
    );
    let said = ok(&["report", "--trainee", "ana", "--history", &history]);
    assert!(said.contains("| liver-2-breathing | 3 | 2 |"), "{said}");
    assert!(dir.path().join("trainees/ana/report.png").is_file());
    // Bad input names itself.
    let out = headless(&["exercise", "no-such-exercise"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("carotid-1-normal"));
    let out = headless(&["report", "--trainee", "nobody", "--history", &history]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("no attempts of nobody"));
    let out = headless(&["exercise", "liver-2-breathing", "--decider", "sleepy"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("scripted, drifting, pressing"));
    let out = headless(&[
        "exercise",
        "liver-2-breathing",
        "--decider",
        "policy:nobody",
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("nobody"));
}
