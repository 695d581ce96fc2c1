//! The essg-cache command end to end: build, inspect, verify, visible, and bad input.

use std::io::Write;
use std::process::{Command, Stdio};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-cache"))
}

fn kitchens() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ithor-kitchens/kitchens")
}

#[test]
fn build_inspect_verify_and_query() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("c.lmdb");
    let out = bin()
        .args(["build", "--quiet", "--image-size", "8", "--kitchens"])
        .arg(kitchens())
        .args(["--scenes", "1,28", "--out"])
        .arg(&cache)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("2 scenes"));

    let out = bin().args(["inspect", "--json"]).arg(&cache).output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["meta"]["scenes"][1]["name"], "FloorPlan28");
    assert_eq!(v["meta"]["params"]["image_size"], 8);
    assert!(v["meta"]["scenes"][0]["gt_nodes"].as_u64().unwrap() > 20);

    let out = bin().arg("verify").arg(&cache).output().unwrap();
    assert!(out.status.success() && String::from_utf8_lossy(&out.stdout).contains("ok"));

    // One pose from arguments: FloorPlan1's start looks at the fridge.
    let out =
        bin().arg("visible").arg(&cache).args(["--scene", "FloorPlan1", "--x", "-1.0", "--z", "1.0", "--rot", "270"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ids: Vec<&str> = v["visible"].as_array().unwrap().iter().map(|o| o["id"].as_str().unwrap()).collect();
    assert!(ids.contains(&"Fridge|-02.10|+00.00|+01.07"), "{ids:?}");

    // Many poses as JSON lines on standard input.
    let mut child = bin().arg("visible").arg(&cache).stdin(Stdio::piped()).stdout(Stdio::piped()).spawn().unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(
            b"{\"scene\":\"FloorPlan1\",\"x\":-1.0,\"z\":1.0,\"rot\":270}\n{\"scene\":\"FloorPlan28\",\"x\":-1.5,\"z\":-1.5,\"rot\":180}\n",
        )
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 2);

    // Regression (`visible` stopped the whole stream at the first pose off the lattice): a bad
    // line gets an error object naming its line and reason, the good lines after it are still
    // answered, and the exit status is nonzero.
    let mut child = bin().arg("visible").arg(&cache).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(
            b"{\"scene\":\"FloorPlan1\",\"x\":40,\"z\":40,\"rot\":0}\nnot json\n\n{\"scene\":\"FloorPlan1\",\"x\":-1.0,\"z\":1.0,\"rot\":270}\n",
        )
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "a failed line makes the exit status nonzero");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 3, "one output line per non-empty input line: {lines:?}");
    assert_eq!(lines[0]["line"], 1);
    assert!(lines[0]["error"].as_str().unwrap().contains("outside the scene's free space"), "{lines:?}");
    assert_eq!(lines[1]["line"], 2);
    assert!(lines[1]["error"].as_str().unwrap().contains("expected"), "{lines:?}");
    assert!(lines[2]["visible"].as_array().is_some_and(|v| !v.is_empty()), "the good line after the bad ones is answered");
    assert!(String::from_utf8_lossy(&out.stderr).contains("2 line(s)"));

    // A pose outside the scene's free space is refused, not answered with nothing.
    let out = bin().arg("visible").arg(&cache).args(["--scene", "FloorPlan1", "--x", "40", "--z", "40", "--rot", "0"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("outside the scene's free space") && err.contains("FloorPlan1"), "{err}");

    // A scene the cache does not hold is named in the error.
    let out = bin().arg("visible").arg(&cache).args(["--scene", "FloorPlan5", "--x", "0", "--z", "0", "--rot", "0"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("FloorPlan5") && err.contains("FloorPlan28") && !err.contains("panicked"), "{err}");
}

#[test]
fn bad_layouts_are_refused_with_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(kitchens().join("FloorPlan2.json")).unwrap();
    let cases = [
        ("FloorPlan901", good[..good.len() / 3].to_string(), "truncated"),
        (
            "FloorPlan902",
            good.replacen("\"objectType\": \"Apple\"", "\"objectType\": \"Unicorn\"", 1).replacen(
                "\"objectType\":\"Apple\"",
                "\"objectType\":\"Unicorn\"",
                1,
            ),
            "Unicorn",
        ),
        ("FloorPlan903", "{\"scene\": 3}".to_string(), "not valid JSON or misses a field"),
    ];
    for (name, text, needle) in cases {
        std::fs::write(dir.path().join(format!("{name}.json")), text).unwrap();
        let out = bin()
            .args(["build", "--quiet", "--kitchens"])
            .arg(dir.path())
            .args(["--scenes", name, "--out"])
            .arg(dir.path().join("x.lmdb"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {err}");
        assert!(err.contains(&format!("{name}.json")) && err.contains(needle) && !err.contains("panicked"), "{name}: {err}");
        assert!(!dir.path().join("x.lmdb").exists(), "no cache is left behind");
    }
}

#[test]
fn check_visibility_prints_benchmark_lines() {
    let out = bin().args(["check-visibility", "--scenes", "1-3", "--kitchens"]).arg(kitchens()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = String::from_utf8_lossy(&out.stdout);
    for key in ["visibility_at_start_precision: ", "visibility_at_start_recall: ", "visibility_interaction_recall: "] {
        let line = s.lines().find(|l| l.starts_with(key)).unwrap_or_else(|| panic!("{key} missing in {s}"));
        let v: f64 = line[key.len()..].trim().parse().unwrap();
        assert!((0.0..=1.0).contains(&v));
    }
}

/// Issue 38 item 6: 4 KiB flipped at offset 20,000,000 of a 5-kitchen cache made `inspect`
/// and `verify` exit 139 (a segfault in LMDB) with no message. A cache of 5 kitchens at
/// 32 px, damaged 4 KiB at a time at offsets across the file (the structure's pages near
/// the start and the end, the records between): each command exits 1 with an error that
/// names the file, or (bytes no record uses) succeeds; none dies of a signal.
#[test]
fn a_corrupted_cache_is_refused_with_a_message_never_a_crash() {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("five.lmdb");
    let out = bin()
        .args(["build", "--quiet", "--image-size", "32", "--kitchens"])
        .arg(kitchens())
        .args(["--scenes", "1-5", "--out"])
        .arg(&cache)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let good = std::fs::read(&cache).unwrap();
    let len = good.len();
    let mut refused = 0;
    for k in 0..16 {
        let at = ((len - 4096) as u64 * k / 15) as usize;
        let mut bad = good.clone();
        bad[at..at + 4096].iter_mut().for_each(|b| *b ^= 0x5a);
        std::fs::write(&cache, &bad).unwrap();
        for cmd in ["inspect", "verify"] {
            let out = bin().arg(cmd).arg(&cache).output().unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.signal(), None, "{cmd} with 4 KiB flipped at {at} of {len}: killed by a signal\n{err}");
            if !out.status.success() {
                assert_eq!(out.status.code(), Some(1), "{cmd}: {err}");
                assert!(err.contains("five.lmdb") && err.contains("error"), "{cmd} at {at}: {err}");
                refused += 1;
            }
        }
    }
    assert!(refused >= 16, "every damaged cache fails verify at least: {refused} refusals");
}
