"""S from Python against a plain numpy computation of the paper's definition."""

import numpy as np
import pytest

import hrapr


def numpy_scores(db_pos, db_emb, q_pos, q_emb, dth):
    """S = max cosine similarity over the entries within dth of the predicted position, else 0."""
    a = db_emb / np.linalg.norm(db_emb, axis=1, keepdims=True)
    b = q_emb / np.linalg.norm(q_emb, axis=1, keepdims=True)
    cos = b @ a.T
    dist = np.linalg.norm(q_pos[:, None, :] - db_pos[None, :, :], axis=2)
    cos[dist > dth] = -np.inf
    s = cos.max(axis=1)
    s[~np.isfinite(s)] = 0.0
    return s


def random_scene(rng, n=400, m=300, d=64):
    db_pos = rng.uniform(0, 2, size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    db_emb = rng.normal(size=(n, d)).astype(np.float32)
    # Queries near training positions (and some far away: S = 0), embeddings near theirs.
    pick = rng.integers(0, n, size=m)
    q_pos = db_pos[pick] + rng.normal(scale=0.1, size=(m, 3))
    q_pos[: m // 10] += 10.0
    q_emb = (db_emb[pick] + rng.normal(scale=0.5, size=(m, d))).astype(np.float32)
    return db_pos, q, db_emb, q_pos, q_emb


@pytest.mark.parametrize("dth", [0.05, 0.2, 0.5])
def test_scores_equal_numpy(dth):
    rng = np.random.default_rng(0)
    db_pos, quats, db_emb, q_pos, q_emb = random_scene(rng)
    db = hrapr.FeatureDb.build(db_pos, quats, db_emb)
    s = db.score(q_pos, q_emb, dth=dth)
    assert s.dtype == np.float32 and s.shape == (len(q_pos),)
    ref = numpy_scores(db_pos, db_emb.astype(np.float64), q_pos, q_emb.astype(np.float64), dth)
    np.testing.assert_allclose(s, ref, atol=2e-6)
    assert (s == 0).sum() >= len(q_pos) // 10
    # Float64 and non-contiguous inputs give the same numbers.
    s64 = db.score(q_pos, q_emb.astype(np.float64), dth=dth)
    strided = np.asfortranarray(q_emb)
    np.testing.assert_allclose(db.score(q_pos, strided, dth=dth), s, atol=1e-7)
    np.testing.assert_allclose(s64, s, atol=1e-6)


def test_f16_save_load_and_metadata(tmp_path):
    rng = np.random.default_rng(1)
    db_pos, quats, db_emb, q_pos, q_emb = random_scene(rng, n=100, m=50, d=32)
    names = [f"seq-01/frame-{i:06d}.color.png" for i in range(100)]
    db = hrapr.FeatureDb.build(db_pos, quats, db_emb, names=names, dtype="f16", scene="room")
    assert (len(db), db.dim, db.dtype) == (100, 32, "f16")
    assert db.names == names
    np.testing.assert_allclose(db.positions, db_pos)
    path = tmp_path / "db.hrdb"
    db.save(path)
    back = hrapr.FeatureDb.load(path)
    s = back.score(q_pos, q_emb, dth=0.3)
    np.testing.assert_array_equal(s, db.score(q_pos, q_emb, dth=0.3))
    ref = numpy_scores(db_pos, db_emb.astype(np.float64), q_pos, q_emb.astype(np.float64), 0.3)
    np.testing.assert_allclose(s, ref, atol=2e-3)


def test_scores_equal_the_cli(tmp_path, hrapr_cli):
    rng = np.random.default_rng(2)
    db_pos, quats, db_emb, q_pos, q_emb = random_scene(rng, n=200, m=100, d=16)
    names = [f"train/{i}.png" for i in range(200)]
    qnames = [f"test/{i}.png" for i in range(100)]
    hrapr.write_poses(tmp_path / "train.txt", names, db_pos, quats)
    qq = np.tile([1.0, 0, 0, 0], (100, 1))
    hrapr.write_poses(tmp_path / "pred.txt", qnames, q_pos, qq)
    np.save(tmp_path / "train.npy", db_emb)
    np.save(tmp_path / "test.npy", q_emb)
    hrapr_cli("db", "build", "--poses", str(tmp_path / "train.txt"), "--features",
              str(tmp_path / "train.npy"), "--out", str(tmp_path / "db.hrdb"))
    hrapr_cli("score", "--db", str(tmp_path / "db.hrdb"), "--predictions", str(tmp_path / "pred.txt"),
              "--features", str(tmp_path / "test.npy"), "--dth", "0.2", "--out", str(tmp_path / "s.txt"))
    cli_names, cli_s = hrapr.read_similarity(tmp_path / "s.txt")
    db = hrapr.FeatureDb.load(tmp_path / "db.hrdb")
    s = dict(zip(qnames, db.score(q_pos, q_emb, dth=0.2).tolist()))
    for n, v in zip(cli_names, cli_s):
        assert abs(s[n] - v) < 1e-6, n


def test_bad_arguments_name_themselves():
    db = hrapr.FeatureDb.build(np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.eye(2, 4, dtype=np.float32))
    with pytest.raises(ValueError, match="positions: expected shape \\[N, 3\\]"):
        db.score(np.zeros((3, 2)), np.ones((3, 4), np.float32))
    with pytest.raises(ValueError, match="embeddings: 5 columns, the database has dimension 4"):
        db.score(np.zeros((3, 3)), np.ones((3, 5), np.float32))
    with pytest.raises(ValueError, match="embeddings: 2 rows for 3 positions"):
        db.score(np.zeros((3, 3)), np.ones((2, 4), np.float32))
    with pytest.raises(ValueError, match="embeddings: expected a 2-D float32 or float64 numpy array, got an array of dtype int64"):
        db.score(np.zeros((3, 3)), np.ones((3, 4), np.int64))
    with pytest.raises(ValueError, match="dth"):
        db.score(np.zeros((3, 3)), np.ones((3, 4), np.float32), dth=-1.0)
    with pytest.raises(ValueError, match="zero norm"):
        hrapr.FeatureDb.build(np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros((1, 4), np.float32))
    with pytest.raises(ValueError, match="dtype"):
        hrapr.FeatureDb.build(np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.ones((1, 4), np.float32), dtype="f8")
    with pytest.raises(FileNotFoundError):
        hrapr.FeatureDb.load("/nonexistent/db.hrdb")


def test_most_similar_equals_numpy_and_gives_the_fallback_pose():
    rng = np.random.default_rng(3)
    db_pos, quats, db_emb, q_pos, q_emb = random_scene(rng, n=300, m=150, d=48)
    db = hrapr.FeatureDb.build(db_pos, quats, db_emb)
    idx, sim = db.most_similar(q_emb)
    assert idx.dtype == np.int64 and sim.dtype == np.float32 and idx.shape == (150,)
    a = db_emb / np.linalg.norm(db_emb, axis=1, keepdims=True)
    b = q_emb / np.linalg.norm(q_emb, axis=1, keepdims=True)
    cos = b.astype(np.float64) @ a.astype(np.float64).T
    np.testing.assert_allclose(sim, cos.max(axis=1), atol=2e-6)
    # The chosen entry is a best one (ties within rounding).
    assert np.all(cos[np.arange(150), idx] >= cos.max(axis=1) - 2e-6)
    # Its pose is the database's, the start of a query with S < γ.
    np.testing.assert_allclose(db.positions[idx], db_pos[idx])
    np.testing.assert_allclose(np.abs(np.sum(db.rotations[idx] * quats[idx], axis=1)), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="embeddings"):
        db.most_similar(q_emb[:, :10])
