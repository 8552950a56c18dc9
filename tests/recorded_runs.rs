//! Runs that must not change when the code is reorganised: a short `huauv train` and a short
//! `huauv distill`, and an evaluation of each, write the files recorded in
//! `tests/data/recorded_runs/` byte for byte. They were recorded at the revision before learning
//! moved out of `src/agents/` into `src/learn/` (issue 35), by the binary of that revision.
//!
//! Every file the runs write is compared, but for what is not behaviour: `state.json`'s `notes`
//! (provenance: the command line, with its temporary folder, and the code revision), the
//! wall-clock `seconds` column of `rounds.csv`, and burn's parameter ids in the networks'
//! `.bpk` files (burn draws them at random per process, outside any seed) with the sizes and
//! hashes `state.json` records of those files. The tensors in them are compared byte for byte.
//! The Adam states (`*_optim.bin`) are burn records keyed by those ids in hash-map order, so
//! they are not compared as bytes; the training run is made in two legs instead, the second
//! resumed from the first's checkpoint, so its networks depend on the Adam states saved.
//!
//! The learner's matrix kernels (gemm) pick AVX-512 or AVX2 at run time and may round
//! differently, so the runs with network updates are recorded per instruction set
//! (`avx2/`, `avx512/`). A run with no update (its whole budget inside the random warm-up: the
//! episodes, the buffer and the seeded initial networks) rounds the same everywhere and is
//! recorded once (`any/`). On a machine whose instruction set has no recording, the test compares
//! that run, and says that the rest went unchecked.
//!
//! To record (on a new instruction set, or after a deliberate change of behaviour):
//! `HUAUV_RECORD=1 cargo test --release --test recorded_runs`, then commit the folder.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn huauv(args: &[&str]) {
    huauv_in(Path::new("."), args)
}

/// `huauv ARGS` run in folder `dir`.
fn huauv_in(dir: &Path, args: &[&str]) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_huauv"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("the binary runs");
    assert!(
        out.status.success(),
        "huauv {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("huauv-recorded-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The instruction set gemm's kernels run with here.
fn instruction_set() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            "avx512"
        } else {
            "avx2"
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH
    }
}

/// Every file under `dir`, by its path relative to `dir` ('/'-separated), with its contents as
/// compared: `state.json` without its notes, `rounds.csv` without its seconds.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
                continue;
            }
            let name = path
                .strip_prefix(root)
                .unwrap()
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/");
            if name.ends_with("_optim.bin") {
                continue;
            }
            let bytes = std::fs::read(&path).unwrap();
            out.insert(name.clone(), comparable(&name, bytes));
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn comparable(name: &str, bytes: Vec<u8>) -> Vec<u8> {
    if name.ends_with("state.json") {
        let mut state: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        let state = state.as_object_mut().unwrap();
        state.remove("notes");
        for file in state["files"].as_array_mut().unwrap() {
            let name = file["name"].as_str().unwrap();
            if name.ends_with(".bpk") || name.ends_with("_optim.bin") {
                file.as_object_mut().unwrap().remove("bytes");
                file.as_object_mut().unwrap().remove("fnv1a64");
            }
        }
        return serde_json::to_vec_pretty(&state).unwrap();
    }
    if name.ends_with(".bpk") {
        return without_param_ids(&bytes);
    }
    if name.ends_with("rounds.csv") {
        let text = String::from_utf8(bytes).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        // A recording holds the file as compared, without the column already.
        let Some(seconds) = header.iter().position(|h| *h == "seconds") else {
            return text.into_bytes();
        };
        let keep = |row: &str| {
            row.split(',')
                .enumerate()
                .filter(|(i, _)| *i != seconds)
                .map(|(_, f)| f)
                .collect::<Vec<_>>()
                .join(",")
        };
        let mut out = keep(&header.join(","));
        for row in lines {
            out.push('\n');
            out.push_str(&keep(row));
        }
        out.push('\n');
        return out.into_bytes();
    }
    bytes
}

/// A burnpack file with every `param_id` (a CBOR unsigned integer after the key) written as
/// zero in its longest form, and the metadata's length (which a shorter id changes) zeroed.
fn without_param_ids(bytes: &[u8]) -> Vec<u8> {
    const KEY: &[u8] = b"\x68param_id";
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i..].starts_with(KEY) {
            out.extend_from_slice(KEY);
            i += KEY.len();
            let width = match bytes[i] {
                0x1b => 8,
                0x1a => 4,
                0x19 => 2,
                0x18 => 1,
                b if b < 0x18 => 0,
                b => panic!("param_id is not an unsigned integer (CBOR head {b:#x})"),
            };
            out.push(0x1b);
            out.extend_from_slice(&[0; 8]);
            i += 1 + width;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    // "NRUB", a 2-byte version, then the metadata's length (4 bytes).
    out[6..10].fill(0);
    out
}

/// Compares what `produced` holds with the recording `name` (or records it, with HUAUV_RECORD).
/// Returns false when there is no recording to compare with.
fn check(produced: &Path, name: &str) -> bool {
    let recorded =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("tests/data/recorded_runs/{name}"));
    let now = files(produced);
    assert!(
        !now.is_empty(),
        "the run wrote nothing in {}",
        produced.display()
    );
    if std::env::var_os("HUAUV_RECORD").is_some() {
        let _ = std::fs::remove_dir_all(&recorded);
        for (file, bytes) in &now {
            let path = recorded.join(file);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, bytes).unwrap();
        }
        eprintln!("recorded {}", recorded.display());
        return true;
    }
    if !recorded.is_dir() {
        return false;
    }
    let then = files(&recorded);
    let names = |m: &BTreeMap<String, Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(names(&now), names(&then), "the files of {name} differ");
    for (file, bytes) in &now {
        assert!(
            *bytes == then[file],
            "{name}/{file} differs from its recording ({} bytes now, {} recorded)",
            bytes.len(),
            then[file].len()
        );
    }
    true
}

/// The evaluation of the policy in folder `dir/run`, named by a path relative to `dir` (the
/// name is a column of `trials.csv`); its `trials.csv` alone in `dir/RUN_eval`.
fn evaluate(dir: &Path, run: &str) {
    let results = dir.join(format!("{run}_results"));
    let out = dir.join(format!("{run}_eval"));
    let policy = format!("dsac:{run}");
    huauv_in(
        dir,
        &[
            "eval",
            "--policy",
            &policy,
            "--scenes",
            "env1",
            "--domains",
            "air,water",
            "--trials",
            "2",
            "--horizon",
            "120",
            "--seed",
            "5",
            "--out",
            results.to_str().unwrap(),
        ],
    );
    std::fs::create_dir_all(&out).unwrap();
    std::fs::copy(results.join("trials.csv"), out.join("trials.csv")).unwrap();
}

const TINY_NETWORKS: [&str; 6] = ["--hidden", "16", "--quantiles", "4", "--batch-size", "16"];

#[test]
fn a_run_inside_its_warm_up_writes_what_was_recorded_on_any_machine() {
    let dir = scratch("warmup");
    let run = dir.join("train");
    let mut args = vec![
        "train",
        "--out",
        run.to_str().unwrap(),
        "--episodes",
        "4",
        "--episode-steps",
        "40",
        "--warmup-steps",
        "100000",
        "--workers",
        "2",
        "--seed",
        "11",
    ];
    args.extend(TINY_NETWORKS);
    huauv(&args);
    assert!(check(&run, "any/train"), "no recording of any/train");
}

#[test]
fn a_short_train_and_distill_and_their_evaluations_write_what_was_recorded() {
    let dir = scratch("learning");
    let set = instruction_set();
    let run = dir.join("train");
    let mut args = vec![
        "train",
        "--out",
        run.to_str().unwrap(),
        "--episodes",
        "6",
        "--episode-steps",
        "40",
        "--warmup-steps",
        "60",
        "--updates-per-step",
        "2",
        "--checkpoint-every",
        "200",
        "--workers",
        "2",
        "--seed",
        "3",
    ];
    args.extend(TINY_NETWORKS);
    huauv(&args);
    // The second leg learns with the Adam states the first saved.
    huauv(&[
        "train",
        "--resume",
        run.to_str().unwrap(),
        "--episodes",
        "10",
    ]);
    evaluate(&dir, "train");

    let student = dir.join("student.toml");
    std::fs::write(&student, "hidden = 16\nseed = 4\n").unwrap();
    let distilled = dir.join("distill");
    huauv(&[
        "distill",
        "--teacher",
        "oracle",
        "--student",
        "new",
        "--student-config",
        student.to_str().unwrap(),
        "--scene",
        "env1",
        "--domain",
        "air",
        "--rounds",
        "3",
        "--steps-per-round",
        "300",
        "--updates-per-round",
        "30",
        "--seed",
        "2",
        "--out",
        distilled.to_str().unwrap(),
    ]);
    evaluate(&dir, "distill");

    let recorded = [
        check(&run, &format!("{set}/train")),
        check(&dir.join("train_eval"), &format!("{set}/train_eval")),
        check(&distilled, &format!("{set}/distill")),
        check(&dir.join("distill_eval"), &format!("{set}/distill_eval")),
    ];
    if recorded.iter().all(|r| !r) {
        eprintln!(
            "no recording for instruction set {set}: the runs with updates went unchecked here \
             (record them with HUAUV_RECORD=1; a_run_inside_its_warm_up_... still checked)"
        );
    } else {
        assert!(
            recorded.iter().all(|r| *r),
            "a recording of {set} is incomplete"
        );
    }
}
