"""`hrapr.Client` against a real `hrapr serve` running the tiny ONNX APR fixture: poses equal
onnxruntime's reference outputs, S equals `FeatureDb.score` of the reference embedding, a numpy
image gives the same answer as its PNG bytes, and error answers raise `ServiceError`."""

import json
import re
import signal
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

import hrapr

FIXTURES = Path(__file__).resolve().parents[2] / "crates" / "hrapr-onnx" / "tests" / "fixtures"


@pytest.fixture(scope="module")
def server(hrapr_exe, tmp_path_factory):
    ref = json.loads((FIXTURES / "reference.json").read_text())["imagenet"]
    emb = np.asarray(ref["embedding"], np.float32)
    rng = np.random.default_rng(0)
    # Database entries near the first image's predicted position: one is its own embedding
    # plus noise, so that S is below 1 and depends on the right embedding.
    n = 6
    positions = np.asarray(ref["position"][0]) + rng.normal(0, 0.05, (n, 3))
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    embeddings = rng.normal(0, 1, (n, emb.shape[1])).astype(np.float32)
    embeddings[0] = emb[0] + rng.normal(0, 0.3, emb.shape[1]).astype(np.float32)
    db = hrapr.FeatureDb.build(positions, quats, embeddings)
    path = tmp_path_factory.mktemp("serve") / "db.safetensors"
    db.save(path)
    proc = subprocess.Popen(
        [hrapr_exe, "serve", "--onnx", str(FIXTURES / "tiny_apr.onnx"),
         "--embedding-output", "embedding", "--db", str(path), "--dth", "0.5",
         "--gamma", "0.9", "--addr", "127.0.0.1:0"],
        stderr=subprocess.PIPE, text=True)
    url = None
    for line in proc.stderr:
        m = re.search(r"listening on (http://\S+)", line)
        if m:
            url = m.group(1)
            break
    assert url, "hrapr serve did not start"
    threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
    yield hrapr.Client(url), db, ref
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 0


def test_localize_equals_onnxruntime_and_the_database(server):
    client, db, ref = server
    for i in range(3):
        png = (FIXTURES / f"img{i}.png").read_bytes()
        a = client.localize(png)
        np.testing.assert_allclose(a["position"], ref["position"][i], atol=1e-5)
        q = np.asarray(ref["rotation"][i], np.float64)
        q /= np.linalg.norm(q)
        got = np.asarray(a["quaternion"])
        assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-5
        s = db.score(np.asarray([a["position"]]), np.asarray([ref["embedding"][i]], np.float32), dth=0.5)
        assert abs(a["similarity"] - s[0]) < 1e-6
        assert a["reliable"] == (a["similarity"] >= 0.9)
        assert a["refined"] is None
    assert 0.0 < client.localize((FIXTURES / "img0.png").read_bytes())["similarity"] < 1.0


def test_a_numpy_image_is_sent_losslessly(server):
    import io

    Image = pytest.importorskip("PIL.Image")
    client, _, _ = server
    png = (FIXTURES / "img1.png").read_bytes()
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert client.localize(pixels)["position"] == client.localize(png)["position"]


def test_score_one_and_many(server):
    client, db, ref = server
    p = np.asarray(ref["position"][:2])
    e = np.asarray(ref["embedding"][:2], np.float32)
    many = client.score(p, e)
    want = db.score(p, e, dth=0.5)
    assert [round(m["similarity"], 6) for m in many] == [round(float(w), 6) for w in want]
    assert abs(client.score(p[0], e[0])["similarity"] - want[0]) < 1e-6


def test_errors_raise_service_error(server):
    client, _, _ = server
    with pytest.raises(hrapr.ServiceError) as e:
        client.score([0, 0, 0], [1.0, 2.0])
    assert e.value.status == 400 and "embedding has 2 values" in e.value.message
    with pytest.raises(hrapr.ServiceError) as e:
        client.localize((FIXTURES / "img0.png").read_bytes(), refine="auto")
    assert e.value.status == 400 and "--field" in e.value.message
    with pytest.raises(ValueError):
        client.localize(b"not an image")
    with pytest.raises(hrapr.ServiceError) as e:
        client.localize(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)
    assert e.value.status == 400
    assert client.health()["status"] == "ok"
    assert 'route="localize"' in client.metrics()
