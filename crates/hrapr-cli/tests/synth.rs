//! End-to-end: `hrapr synth` writes a dataset the loaders read, skips finished work, refuses
//! to write into a foreign folder, and draws its previews.

mod common;
use common::*;

#[test]
fn synth_room_and_street() {
    let dir = tempfile::tempdir().unwrap();
    let room = dir.path().join("room");
    let prev = dir.path().join("preview");
    let args = [
        "synth",
        "--scene",
        "room",
        "--out",
        room.to_str().unwrap(),
        "--train-frames",
        "16",
        "--test-frames",
        "6",
        "--size",
        "64x48",
        "--seed",
        "3",
        "--preview",
        prev.to_str().unwrap(),
    ];
    run_ok(&args);
    let ds = hrapr_io::dataset::Dataset::open(&room).unwrap();
    assert_eq!((ds.train.len(), ds.test.len()), (16, 6));
    assert_eq!((ds.intrinsics.width, ds.intrinsics.height), (64, 48));
    for f in ["contact_sheet.png", "trajectories.png", "trajectories.svg"] {
        assert!(std::fs::metadata(prev.join(f)).unwrap().len() > 500, "{f}");
    }
    let svg = std::fs::read_to_string(prev.join("trajectories.svg")).unwrap();
    assert!(svg.contains("training cameras (16)") && svg.contains("x (m)"));
    // Skip-if-done: the dataset is left as it is.
    let before = std::fs::metadata(room.join("scene.json"))
        .unwrap()
        .modified()
        .unwrap();
    let out = hrapr().args(args).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("skipping"));
    assert_eq!(
        std::fs::metadata(room.join("scene.json"))
            .unwrap()
            .modified()
            .unwrap(),
        before
    );
    // --overwrite regenerates the same bytes (same seed).
    let pose = std::fs::read(room.join("seq-05/frame-000001.color.png")).unwrap();
    let mut again = args.to_vec();
    again.push("--overwrite");
    run_ok(&again);
    assert_eq!(
        std::fs::read(room.join("seq-05/frame-000001.color.png")).unwrap(),
        pose
    );
    // A folder that is not a generated dataset is never written into.
    let foreign = dir.path().join("mine");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "keep me").unwrap();
    let e = run_err(&[
        "synth",
        "--scene",
        "street",
        "--out",
        foreign.to_str().unwrap(),
        "--train-frames",
        "8",
        "--test-frames",
        "3",
        "--size",
        "32x24",
        "--overwrite",
    ]);
    assert!(
        e.contains("is not empty and holds no generated dataset"),
        "{e}"
    );
    // The street in the Cambridge layout.
    let street = dir.path().join("street");
    run_ok(&[
        "synth",
        "--scene",
        "street",
        "--out",
        street.to_str().unwrap(),
        "--train-frames",
        "8",
        "--test-frames",
        "3",
        "--size",
        "32x24",
    ]);
    assert!(
        street.join("dataset_train.txt").exists() && street.join("seq1/frame00001.png").exists()
    );
    let e = run_err(&["synth", "--scene", "garden", "--out", "x"]);
    assert!(e.contains("unknown scene `garden`"), "{e}");
    let e = run_err(&["synth", "--scene", "room", "--out", "x", "--size", "64by48"]);
    assert!(e.contains("is not WxH"), "{e}");
}

#[test]
fn synth_indoor_writes_one_7scenes_folder_per_scene() {
    let dir = tempfile::tempdir().unwrap();
    let multi = dir.path().join("multi");
    let args = [
        "synth",
        "--scene",
        "indoor",
        "--out",
        multi.to_str().unwrap(),
        "--train-frames",
        "8",
        "--test-frames",
        "6",
        "--size",
        "48x36",
    ];
    run_ok(&args);
    let mut firsts = Vec::new();
    for name in ["chess", "fire", "kitchen", "stairs"] {
        let ds = hrapr_io::dataset::Dataset::open(&multi.join(name)).unwrap();
        assert_eq!((ds.train.len(), ds.test.len()), (8, 6), "{name}");
        assert!(multi.join(name).join("TrainSplit.txt").is_file(), "{name}");
        firsts.push(std::fs::read(multi.join(name).join("seq-01/frame-000000.color.png")).unwrap());
    }
    // Four different rooms, not one room four times.
    for i in 0..4 {
        for j in i + 1..4 {
            assert_ne!(firsts[i], firsts[j], "scenes {i} and {j} look the same");
        }
    }
    let out = hrapr().args(args).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("skipping"));
    // A list of scenes, and a scene given twice.
    let two = dir.path().join("two");
    run_ok(&[
        "synth",
        "--scene",
        "fire,room",
        "--out",
        two.to_str().unwrap(),
        "--train-frames",
        "4",
        "--test-frames",
        "3",
        "--size",
        "32x24",
    ]);
    assert!(two.join("room/scene.json").is_file() && two.join("fire/scene.json").is_file());
    let out = hrapr()
        .args([
            "synth",
            "--scene",
            "fire,fire",
            "--out",
            two.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("given twice"));
}

/// Every file under `dir` but the records and their locks, by relative path.
fn files_of(dir: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if !hrapr_io::record::is_record(&p) {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Two processes writing one output folder with different seeds at once: the folder ends as
/// one whole dataset, the one its record's seed generates.
#[test]
fn two_writers_of_one_output_leave_one_whole_result_and_its_record() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("room");
    let args = |seed: &str, out: &std::path::Path| -> Vec<String> {
        [
            "synth",
            "--scene",
            "room",
            "--train-frames",
            "24",
            "--test-frames",
            "8",
            "--size",
            "96x72",
            "--seed",
            seed,
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect()
    };
    let bin = assert_cmd::cargo::cargo_bin("hrapr");
    let spawn = |seed: &str| {
        std::process::Command::new(&bin)
            .args(args(seed, &out))
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn("1"), spawn("2"));
    for child in [a, b] {
        let o = child.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stage.record.json")).unwrap())
            .unwrap();
    let seed = record["settings"]["seed"].to_string();
    let fresh = dir.path().join("fresh");
    run_ok(
        &args(&seed, &fresh)
            .iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>(),
    );
    let (got, want) = (files_of(&out), files_of(&fresh));
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &want {
        assert!(got[name] == *bytes, "{name} differs from seed {seed}'s");
    }
}
