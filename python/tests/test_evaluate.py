"""hrapr.evaluate against `hrapr eval --json` on the authors' DFNet files."""

import json

import numpy as np
import pytest

import hrapr

# (dataset, scene, similarity file, γ, steps for reliable queries): the paper's settings.
SCENES = [
    ("7Scenes", "fire", "fire_simi_20.txt", 0.95, 10),
    ("7Scenes", "chess", "chess_simi_20.txt", 0.90, 10),
    ("7Scenes", "redkitchen", "kitchen_simi_20.txt", 0.98, 10),
    ("Cambridge", "ShopFacade", "ShopFacade_simi_150.txt", 0.98, 30),
    ("Cambridge", "KingsCollege", "KingsCollege_simi_150.txt", 0.96, 30),
]


def close(a, b, path="$"):
    """Same keys everywhere; numbers equal to 1e-12 relative (JSON float printing)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), f"{path}: {sorted(a)} vs {sorted(b)}"
        for k in a:
            close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15), path
    else:
        assert a == b, path


@pytest.mark.parametrize("dataset,scene,simi,gamma,hs", SCENES)
def test_evaluate_equals_cli(dfnet, hrapr_cli, dataset, scene, simi, gamma, hs):
    f = lambda n: str(dfnet / dataset / f"{scene}_{n}.txt")
    sim = str(dfnet / "simi_ranking" / simi)
    refined = {10: f("Nefes_10"), 30: f("Nefes_30"), 50: f("Nefes_50")}
    args = ["eval", "--gt", f("test_gt"), "--predictions", f("predict"), "--similarity", sim,
            "--gamma", str(gamma), "--hs-steps", str(hs), "--ls-steps", "50", "--json"]
    for n, p in refined.items():
        args += ["--refined", f"{n}={p}"]
    cli = json.loads(hrapr_cli(*args))
    py = hrapr.evaluate(f("test_gt"), f("predict"), similarity=sim, gamma=gamma,
                        refined=refined, hs_steps=hs, ls_steps=50)
    close(py, cli)
    # The same from arrays in memory.
    as_tuple = lambda p: hrapr.read_poses(p)
    mem = hrapr.evaluate(as_tuple(f("test_gt")), as_tuple(f("predict")),
                         similarity=hrapr.read_similarity(sim), gamma=gamma,
                         refined={n: as_tuple(p) for n, p in refined.items()},
                         hs_steps=hs, ls_steps=50)
    close(mem, cli)


def test_defaults_and_no_similarity(dfnet, hrapr_cli):
    gt = str(dfnet / "7Scenes" / "heads_test_gt.txt")
    pred = str(dfnet / "7Scenes" / "heads_predict.txt")
    close(hrapr.evaluate(gt, pred), json.loads(hrapr_cli("eval", "--gt", gt, "--predictions", pred, "--json")))


def test_fire_reproduces_the_paper(dfnet):
    d = dfnet / "7Scenes"
    r = hrapr.evaluate(d / "fire_test_gt.txt", d / "fire_predict.txt",
                       similarity=dfnet / "simi_ranking" / "fire_simi_20.txt", gamma=0.95,
                       refined={10: d / "fire_Nefes_10.txt", 50: d / "fire_Nefes_50.txt"})
    # The shared README's facts, measured with the upstream evaluation.
    assert r["filter"]["retained"] == pytest.approx(0.2075)
    assert r["hierarchical"]["median_t_m"] == pytest.approx(0.020, abs=5e-4)
    assert r["hierarchical"]["avg_steps"] == pytest.approx(41.7)


def test_errors(dfnet, tmp_path):
    gt = dfnet / "7Scenes" / "fire_test_gt.txt"
    bad = tmp_path / "pred.txt"
    lines = gt.read_text().splitlines()
    lines[4] = lines[4].rsplit(" ", 1)[0] + " nan"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(hrapr.HraprError, match=r"pred.txt:5: field `qz` is not finite"):
        hrapr.evaluate(gt, bad)
    with pytest.raises(ValueError, match="predictions: expected a path or a"):
        hrapr.evaluate(gt, 42)
    names, p, q = hrapr.read_poses(gt)
    with pytest.raises(ValueError, match="predictions: 2000 names, 1999 positions"):
        hrapr.evaluate(gt, (names, p[1:], q))
    with pytest.raises(ValueError, match="predictions quaternions: expected shape"):
        hrapr.evaluate(gt, (names, p, q[:, :3]))
    with pytest.raises(hrapr.HraprError, match="image"):
        hrapr.evaluate(gt, (names[:10], p[:10], q[:10]))
