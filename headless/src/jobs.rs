//! `--jobs N` of a sweep (`collect`, `eval --task carotid|liver`, `export lerobot`): N processes of
//! this binary, each running shard `j/N` of the run, the mechanism a cluster's array job uses
//! (`deploy/`) on one machine; their progress is summed into one bar, and the command then merges
//! their outputs as `merge` does.

use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result, bail};
use indicatif::ProgressBar;
use sono_scan::shard::Shard;

/// Set for a child: its progress bars report on stderr instead of drawing.
const PROGRESS_ENV: &str = "SONODOJO_PROGRESS_TO_PARENT";
/// The start of a progress line on a child's stderr: `MARK POSITION LENGTH`.
const MARK: &str = "\u{1e}sonodojo-progress";

/// Whether this process is a child of `--jobs` (its bars report to the parent).
pub fn is_child() -> bool {
    std::env::var_os(PROGRESS_ENV).is_some()
}

/// A child's bar: hidden, its position written to stderr five times a second and when it ends.
pub fn child_bar(len: u64) -> ProgressBar {
    let bar = ProgressBar::hidden();
    bar.set_length(len);
    let watched = bar.clone();
    std::thread::spawn(move || {
        loop {
            let done = watched.is_finished();
            eprintln!(
                "{MARK} {} {}",
                watched.position(),
                watched.length().unwrap_or(0)
            );
            if done {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
    });
    bar
}

/// This process's arguments without the options named in `drop` (each with its value, as
/// `--name VALUE` or `--name=VALUE`), for a child to be given its own.
pub fn own_args_without(drop: &[&str]) -> Vec<OsString> {
    let mut out = Vec::new();
    let mut args = std::env::args_os().skip(1);
    while let Some(a) = args.next() {
        let text = a.to_string_lossy();
        if drop.iter().any(|d| text == *d) {
            args.next();
            continue;
        }
        if drop.iter().any(|d| text.starts_with(&format!("{d}="))) {
            continue;
        }
        out.push(a);
    }
    out
}

/// Runs `jobs` children, child `j` with `args(shard j/jobs)`; sums their progress into a bar named
/// `what` (none if `quiet`); passes their standard output on if `forward_stdout`. Fails, naming each
/// failed shard with the end of its error output, if any child does.
pub fn run_children(
    jobs: u64,
    what: &str,
    quiet: bool,
    forward_stdout: bool,
    args: impl Fn(Shard) -> Vec<OsString>,
) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find this program to run its shards")?;
    let bar = crate::train::bar(quiet, 0, &format!("{what} ({jobs} processes)"));
    let progress = Arc::new(Mutex::new(vec![(0u64, 0u64); jobs as usize]));
    let mut running = Vec::new();
    for shard in Shard::all(jobs) {
        let args = args(shard);
        let mut child = Command::new(&exe)
            .args(&args)
            .env(PROGRESS_ENV, "1")
            .stdin(Stdio::null())
            .stdout(if forward_stdout {
                Stdio::piped()
            } else {
                Stdio::null()
            })
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        let j = shard.index as usize;
        let stderr = child.stderr.take().context("a child's error output")?;
        let (progress, shown) = (Arc::clone(&progress), bar.clone());
        let errors = std::thread::spawn(move || {
            let mut tail = std::collections::VecDeque::new();
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let numbers = line.strip_prefix(MARK).map(|rest| {
                    rest.split_whitespace()
                        .filter_map(|v| v.parse::<u64>().ok())
                        .collect::<Vec<_>>()
                });
                match numbers.as_deref() {
                    Some([pos, len]) => {
                        let mut p = progress.lock().expect("progress");
                        p[j] = (*pos, *len);
                        shown.set_length(p.iter().map(|x| x.1).sum());
                        shown.set_position(p.iter().map(|x| x.0).sum());
                    }
                    Some(_) => {}
                    None => {
                        tail.push_back(line);
                        if tail.len() > 20 {
                            tail.pop_front();
                        }
                    }
                }
            }
            tail.into_iter().collect::<Vec<_>>().join("\n")
        });
        let out = child.stdout.take().map(|stdout| {
            let shown = bar.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    shown.suspend(|| println!("{line}"));
                }
            })
        });
        running.push((shard, args, child, errors, out));
    }
    let mut failed = Vec::new();
    for (shard, args, mut child, errors, out) in running {
        let status = child.wait().context("waiting for a shard")?;
        let tail = errors.join().unwrap_or_default();
        if let Some(out) = out {
            let _ = out.join();
        }
        if !status.success() {
            let line: Vec<String> = args
                .iter()
                .map(|a| a.to_string_lossy().into_owned())
                .collect();
            failed.push(format!(
                "shard {shard} (`{} {}`) {status}:\n{tail}",
                exe.display(),
                line.join(" ")
            ));
        }
    }
    bar.finish_and_clear();
    if !failed.is_empty() {
        bail!(
            "{} of {jobs} shards failed\n{}",
            failed.len(),
            failed.join("\n")
        );
    }
    Ok(())
}

/// `--jobs` with `--shard`: a shard runs in one process.
pub fn check_whole(jobs: u64, shard: Shard) -> Result<()> {
    if jobs > 1 && !shard.is_whole() {
        bail!(
            "--jobs {jobs} with --shard {shard}: a shard runs as one process; split the sweep into \
             more shards instead"
        );
    }
    Ok(())
}

/// Where the children of a `--jobs` run whose output is `out` write their shards: beside it.
pub fn parts_dir(out: &std::path::Path) -> std::path::PathBuf {
    let name = out
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
    out.with_file_name(format!("{name}.jobs"))
}

/// Removes the children's shards once merged.
pub fn remove_parts(parts: &std::path::Path) -> Result<()> {
    std::fs::remove_dir_all(parts)
        .with_context(|| format!("cannot remove the shards in {}", parts.display()))
}
