//! `hrapr perturb` end to end: every output pose is at the asked distance and angle from its
//! input (checked here with an independent quaternion angle), the same seed repeats, another
//! seed moves elsewhere, and bad settings are refused.

use assert_cmd::Command;
use hrapr_io::pose_file::read_pose_file;

#[test]
fn perturbed_poses_are_at_the_asked_error() {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("gt.txt");
    std::fs::write(
        &input,
        "seq-01/frame-000000.color.png 0.1 -0.5 0.4 0.2953 0.9532 0.0453 0.0455\n\
         seq-01/frame-000001.color.png 1.0 2.0 3.0 1 0 0 0\n\
         seq-01/frame-000002.color.png -2.0 0.5 1.5 0.5 0.5 0.5 0.5\n",
    )
    .unwrap();
    let run = |seed: &str, out: &std::path::Path| {
        Command::cargo_bin("hrapr")
            .unwrap()
            .args([
                "perturb",
                "--translation",
                "1",
                "--rotation",
                "5",
                "--seed",
                seed,
            ])
            .arg("--poses")
            .arg(&input)
            .arg("--out")
            .arg(out)
            .assert()
            .success();
        read_pose_file(out).unwrap()
    };
    let (a, b, c) = (
        run("3", &tmp.path().join("a.txt")),
        run("3", &tmp.path().join("b.txt")),
        run("4", &tmp.path().join("c.txt")),
    );
    let gt = read_pose_file(&input).unwrap();
    assert_eq!(a.len(), 3);
    for g in gt.iter() {
        let p = a.get(&g.name).unwrap();
        let d = p.centre - g.pose.centre;
        assert!(
            (d.norm() - 1.0).abs() < 1e-6,
            "{}: moved {}",
            g.name,
            d.norm()
        );
        // The angle between two unit quaternions: 2 acos |⟨q1, q2⟩|.
        let (q1, q2) = (p.wxyz(), g.pose.wxyz());
        let dot: f64 = q1.iter().zip(&q2).map(|(x, y)| x * y).sum::<f64>().abs();
        let angle = 2.0 * dot.min(1.0).acos().to_degrees();
        assert!((angle - 5.0).abs() < 1e-4, "{}: turned {angle}°", g.name);
        assert_eq!(b.get(&g.name).unwrap().centre, p.centre);
        assert_ne!(c.get(&g.name).unwrap().centre, p.centre);
    }
    Command::cargo_bin("hrapr")
        .unwrap()
        .args([
            "perturb",
            "--translation",
            "1",
            "--rotation",
            "200",
            "--out",
        ])
        .arg(tmp.path().join("d.txt"))
        .arg("--poses")
        .arg(&input)
        .assert()
        .failure()
        .stderr(predicates::str::contains(
            "rotation must be between 0 and 180",
        ));
}
