//! The build's provenance: the commit the binaries are built from and whether the tracked
//! files that make a run (all but `docs/` and Markdown) differed from it, as `SC_COMMIT` and
//! `SC_DIRTY` (`unknown` and `false` outside a git checkout). Reruns when HEAD, its branch, the
//! index or one of those files changes, so that the flag is the build's.

use std::path::Path;
use std::process::Command;

/// What `git` prints, trimmed; `None` if it fails or is not there.
fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// The files that make a run: everything but the docs.
const PATHSPEC: [&str; 3] = [".", ":(exclude)docs", ":(exclude)*.md"];

fn main() {
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let top = git(&["rev-parse", "--show-toplevel"]);
    let in_top = |args: &[&str]| {
        let top = top.as_deref()?;
        let mut all = vec!["-C", top];
        all.extend_from_slice(args);
        git(&all)
    };
    let mut status = vec!["status", "--porcelain", "--untracked-files=no", "--"];
    status.extend(PATHSPEC);
    let dirty = in_top(&status).is_some_and(|s| !s.is_empty());
    println!("cargo:rustc-env=SC_COMMIT={commit}");
    println!("cargo:rustc-env=SC_DIRTY={dirty}");
    let Some(top) = top.as_deref() else {
        return;
    };
    let mut watched = vec!["HEAD".to_string(), "index".into(), "packed-refs".into()];
    watched.extend(git(&["symbolic-ref", "-q", "HEAD"]));
    for w in watched {
        if let Some(path) = git(&["rev-parse", "--path-format=absolute", "--git-path", &w]) {
            if Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
    let mut files = vec!["ls-files", "--"];
    files.extend(PATHSPEC);
    if let Some(files) = in_top(&files) {
        for f in files.lines() {
            println!("cargo:rerun-if-changed={top}/{f}");
        }
    }
}
