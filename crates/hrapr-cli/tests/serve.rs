//! `hrapr serve` end to end on a quick demo's folder: the service's poses and S equal the demo's
//! `predictions.txt` / `similarity.txt` (one at a time and in concurrent batches), `/v1/score`
//! equals S from the demo's embeddings, `refine=auto` equals the demo's escalating run, bad
//! requests get 4xx JSON errors, a burst gets only 200s and 503s, the deadline gives 504,
//! `/metrics` counts, and SIGTERM exits 0.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(demo: &Path, extra: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hrapr"))
            .args(["serve", "--demo"])
            .arg(demo)
            .args(["--addr", "127.0.0.1:0"])
            .args(extra)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let addr = loop {
            let line = lines
                .next()
                .expect("hrapr serve exited before listening")
                .unwrap();
            eprintln!("{line}");
            if let Some(rest) = line.split("listening on http://").nth(1) {
                break rest.trim().to_string();
            }
        };
        // Keep reading, so that the server never blocks on a full pipe.
        std::thread::spawn(move || lines.for_each(drop));
        Server { child, addr }
    }

    fn terminate(mut self) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        assert!(Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success());
        self.child.wait().unwrap()
    }
}

struct Reply {
    status: u16,
    headers: String,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "HTTP {}: not JSON ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }
}

/// One HTTP/1.1 request on its own connection.
fn request(addr: &str, method: &str, path: &str, content_type: Option<&str>, body: &[u8]) -> Reply {
    send(addr, method, path, content_type, body.len(), body)
}

/// A request whose head declares `length` bytes of body, of which `body` is sent.
fn send(
    addr: &str,
    method: &str,
    path: &str,
    content_type: Option<&str>,
    length: usize,
    body: &[u8],
) -> Reply {
    let mut s = TcpStream::connect(addr).unwrap();
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {length}\r\n"
    );
    if let Some(t) = content_type {
        head.push_str(&format!("Content-Type: {t}\r\n"));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(body).unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)
        .expect("the server reset the connection");
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP answer");
    let headers = String::from_utf8_lossy(&raw[..split]).to_string();
    let status = headers.split(' ').nth(1).unwrap().parse().unwrap();
    let mut body = raw[split + 4..].to_vec();
    if headers
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = dechunk(&body);
    }
    Reply {
        status,
        headers,
        body,
    }
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line = b.windows(2).position(|w| w == b"\r\n").unwrap();
        let n = usize::from_str_radix(std::str::from_utf8(&b[..line]).unwrap().trim(), 16).unwrap();
        if n == 0 {
            return out;
        }
        out.extend_from_slice(&b[line + 2..line + 2 + n]);
        b = &b[line + 2 + n + 2..];
    }
}

fn localize(addr: &str, image: &[u8], query: &str) -> Reply {
    request(
        addr,
        "POST",
        &format!("/v1/localize{query}"),
        Some("image/png"),
        image,
    )
}

/// `name → values` of a whitespace-separated file (pose or similarity file).
fn table(path: &Path) -> Vec<(String, Vec<f64>)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let mut f = l.split_whitespace();
            let name = f.next().unwrap().to_string();
            (name, f.map(|v| v.parse().unwrap()).collect())
        })
        .collect()
}

fn pose_of(v: &serde_json::Value) -> Vec<f64> {
    let mut out: Vec<f64> = v["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    out.extend(
        v["quaternion"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap()),
    );
    out
}

fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= tol, "{what}: {a:?} against {b:?}");
    }
}

fn quick_demo(root: &Path) -> PathBuf {
    let out = root.join("demo");
    let ok = Command::new(env!("CARGO_BIN_EXE_hrapr"))
        .args(["demo", "--quick", "--out"])
        .arg(&out)
        .status()
        .unwrap()
        .success();
    assert!(ok, "hrapr demo --quick failed");
    out
}

#[test]
fn the_service_answers_as_the_batch_commands_and_survives_bad_requests_and_bursts() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = quick_demo(tmp.path());
    let scene = demo.join("room");
    let predictions = table(&demo.join("predictions.txt"));
    let similarity = table(&demo.join("similarity.txt"));
    let server = Server::start(&demo, &["--max-queue", "8", "--batch", "4"]);
    let addr = server.addr.clone();
    let image = |name: &str| std::fs::read(scene.join(name)).unwrap();

    // One at a time: batches of one.
    for ((name, pose), (sname, s)) in predictions.iter().zip(&similarity).take(20) {
        assert_eq!(name, sname);
        let r = localize(&addr, &image(name), "");
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let a = r.json();
        assert_close(&pose_of(&a), pose, 1e-9, name);
        assert_close(&[a["similarity"].as_f64().unwrap()], s, 1e-7, name);
        assert!(a["refined"].is_null());
    }

    // Together: batches of up to four give the same numbers; a burst past the queue gets 503s,
    // never a reset.
    let burst: Vec<_> = (0..64)
        .map(|i| {
            let (name, pose) = predictions[i % predictions.len()].clone();
            let (addr, bytes) = (addr.clone(), image(&name));
            std::thread::spawn(move || (name, pose, localize(&addr, &bytes, "")))
        })
        .collect();
    let mut counts = [0usize; 2];
    for t in burst {
        let (name, pose, r) = t.join().unwrap();
        match r.status {
            200 => {
                assert_close(&pose_of(&r.json()), &pose, 1e-9, &name);
                counts[0] += 1;
            }
            503 => {
                assert!(r.headers.to_ascii_lowercase().contains("retry-after"));
                assert!(r.json()["error"].is_string());
                counts[1] += 1;
            }
            s => panic!("burst: HTTP {s}: {}", String::from_utf8_lossy(&r.body)),
        }
    }
    eprintln!(
        "burst of 64: {} answered, {} refused (503)",
        counts[0], counts[1]
    );
    assert!(counts[0] >= 8, "{counts:?}");
    let h = request(&addr, "GET", "/health", None, b"");
    assert_eq!((h.status, h.json()["status"].as_str()), (200, Some("ok")));

    // The uncertainty module alone: S of the demo's own embeddings and predictions.
    let features = hrapr_io::npy::read_npy_matrix(&demo.join("test_features.npy")).unwrap();
    let (name, pose) = &predictions[3];
    let body = serde_json::json!({
        "position": &pose[..3],
        "quaternion": &pose[3..],
        "embedding": &features.data[3 * features.cols..4 * features.cols],
    });
    let r = request(
        &addr,
        "POST",
        "/v1/score",
        Some("application/json"),
        body.to_string().as_bytes(),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_close(
        &[r.json()["similarity"].as_f64().unwrap()],
        &similarity[3].1,
        1e-7,
        name,
    );
    let batch = serde_json::json!([body, body]);
    let r = request(
        &addr,
        "POST",
        "/v1/score",
        Some("application/json"),
        batch.to_string().as_bytes(),
    );
    assert_eq!(r.json().as_array().map(Vec::len), Some(2));

    // refine=auto: the demo's escalating run for the same query, to the last digit.
    let escalate = table(&demo.join("refine").join("escalate.txt"));
    let (name, refined) = &escalate[0];
    let r = localize(&addr, &image(name), "?refine=auto");
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let a = r.json();
    assert_close(&pose_of(&a["refined"]), refined, 1e-9, name);
    assert!(a["refined"]["steps"].as_u64().unwrap() > 0);

    // Bad requests: 4xx JSON errors naming what is wrong.
    let png = image(&predictions[0].0);
    let bad: Vec<(Reply, u16)> = vec![
        (localize(&addr, b"", ""), 400),
        (localize(&addr, &[7u8; 5000], ""), 400),
        (localize(&addr, &png[..png.len() / 2], ""), 400),
        (localize(&addr, &png, "?refine=lots"), 400),
        (localize(&addr, &png, "?refine=100000"), 400),
        (
            request(&addr, "POST", "/v1/localize", Some("text/plain"), &png),
            415,
        ),
        (request(&addr, "POST", "/v1/localize", None, &png), 415),
        (
            request(
                &addr,
                "POST",
                "/v1/score",
                Some("application/json"),
                b"{\"position\": [1, 2",
            ),
            400,
        ),
        (
            request(
                &addr,
                "POST",
                "/v1/score",
                Some("application/json"),
                br#"{"position": [1, 2, 3], "embedding": [1, 2]}"#,
            ),
            400,
        ),
        (
            request(&addr, "POST", "/v1/score", Some("text/csv"), b"1,2"),
            415,
        ),
        (
            send(
                &addr,
                "POST",
                "/v1/localize",
                Some("image/png"),
                17 << 20,
                b"",
            ),
            413,
        ),
        (request(&addr, "GET", "/v2/anything", None, b""), 404),
    ];
    for (i, (r, want)) in bad.iter().enumerate() {
        assert_eq!(
            r.status,
            *want,
            "bad request {i}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let e = r.json()["error"].as_str().map(str::to_string);
        assert!(e.is_some_and(|e| !e.is_empty()), "bad request {i}");
    }

    let m = String::from_utf8(request(&addr, "GET", "/metrics", None, b"").body).unwrap();
    let line = m
        .lines()
        .find(|l| l.starts_with("hrapr_requests_total{route=\"localize\",status=\"200\"}"))
        .expect("localize counted");
    let n: f64 = line.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(n >= 20.0 + counts[0] as f64, "{line}");
    assert!(m.contains("hrapr_batch_size_count"));
    assert!(server.terminate().success(), "SIGTERM must exit 0");

    // A deadline shorter than a refinement: 504, and the server goes on.
    let server = Server::start(&demo, &["--timeout-ms", "200"]);
    let r = localize(&server.addr, &png, "?refine=50");
    assert_eq!(r.status, 504, "{}", String::from_utf8_lossy(&r.body));
    let r = request(&server.addr, "GET", "/health", None, b"");
    assert_eq!(r.status, 200);
    assert!(server.terminate().success());
}
