//! Records the git revision the crate is built from (`HUAUV_GIT_REVISION`), so that a
//! checkpoint can say which code trained it: the commit, with `-dirty` when tracked files
//! differ from it. Outside a git checkout (a crates.io or tarball build) nothing is set and the
//! checkpoint says "revision not recorded".

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    // Rerun when the commit moves (HEAD, the branch ref, packed refs) or a source changes
    // (which may make the tree dirty); not on every build. Only paths that exist: cargo
    // counts a missing one as changed, and would rebuild the crate on every build.
    let watch = |path: &Path| {
        if path.exists() {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    };
    if let Some(git_dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let git_dir = Path::new(&git_dir);
        watch(&git_dir.join("HEAD"));
        // In a linked worktree the branch refs live in the common folder, not beside HEAD.
        let common = git(&["rev-parse", "--path-format=absolute", "--git-common-dir"]);
        let refs_dir = common.as_deref().map_or(git_dir, Path::new);
        watch(&refs_dir.join("packed-refs"));
        if let Some(reference) = git(&["symbolic-ref", "-q", "HEAD"]) {
            watch(&refs_dir.join(reference));
        }
    }
    for path in [
        "src",
        "shaders",
        "scenes",
        "assets",
        "Cargo.toml",
        "build.rs",
    ] {
        watch(Path::new(path));
    }
    let Some(commit) = git(&["rev-parse", "HEAD"]) else {
        return;
    };
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    let suffix = if dirty { "-dirty" } else { "" };
    println!("cargo:rustc-env=HUAUV_GIT_REVISION={commit}{suffix}");
}
