"""The four-fold yardstick (benchmarks/folds.py) and its paired bootstrap (yoho.metrics)."""

import gzip
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import make_tiny_benchmark
from yoho.metrics import paired_bootstrap

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
pytest.importorskip("torch")
import folds  # noqa: E402


# ----------------------------------------------------------------------------- the bootstrap

def test_bootstrap_of_a_constant_difference_is_that_constant():
    mean, low, high = paired_bootstrap(np.full(40, 0.25), n_boot=500)
    assert mean == low == high == 0.25


def test_bootstrap_keeps_every_stratum_at_its_size():
    # 10 pairs of one fold all +1, 30 of another all -1: a draw that keeps the folds' sizes
    # always averages -0.5; one that pooled them would spread widely.
    d = np.r_[np.ones(10), -np.ones(30)]
    strata = np.r_[np.zeros(10), np.ones(30)]
    assert paired_bootstrap(d, strata, n_boot=500) == (-0.5, -0.5, -0.5)
    mean, low, high = paired_bootstrap(d, None, n_boot=2000)
    assert mean == -0.5 and low < -0.6 and high > -0.4


def test_bootstrap_per_stratum_weighs_every_stratum_alike():
    d = np.r_[np.ones(10), np.zeros(30)]
    strata = np.r_[np.zeros(10), np.ones(30)]
    assert paired_bootstrap(d, strata, n_boot=300) == (0.25, 0.25, 0.25)
    assert paired_bootstrap(d, strata, n_boot=300, per_stratum=True) == (0.5, 0.5, 0.5)


def test_bootstrap_is_seeded_and_covers_the_mean(rng):
    d = rng.normal(0.05, 0.3, size=300)
    a, b = paired_bootstrap(d, n_boot=2000, seed=3), paired_bootstrap(d, n_boot=2000, seed=3)
    assert a == b
    mean, low, high = a
    se = d.std(ddof=1) / np.sqrt(len(d))
    assert low < mean < high
    assert abs((high - low) - 2 * 1.96 * se) < 0.25 * 2 * 1.96 * se  # about the normal interval
    assert paired_bootstrap(d, n_boot=2000, seed=4) != a


def test_bootstrap_refuses_nan_and_mismatched_strata():
    with pytest.raises(ValueError):
        paired_bootstrap(np.array([0.0, np.nan]))
    with pytest.raises(ValueError):
        paired_bootstrap(np.zeros(3), np.zeros(4))
    assert all(np.isnan(paired_bootstrap(np.array([]))))


# ----------------------------------------------------------------------------- recipes

def test_a_recipe_is_named_by_what_it_resolves_to():
    from yoho.train.trainer import TrainConfig

    default = folds.resolve_recipe({})
    explicit = folds.resolve_recipe({"patches_per_pair": TrainConfig.patches_per_pair,
                                     "epochs": list(TrainConfig.epochs)})
    assert folds.recipe_hash(default) == folds.recipe_hash(explicit)
    assert folds.recipe_hash(folds.resolve_recipe({"patches_per_pair": 128})) != folds.recipe_hash(default)
    assert "val_scene" not in default and "out" not in default
    with pytest.raises(TypeError):
        folds.resolve_recipe({"no_such_field": 1})


def test_a_start_checkpoint_names_a_recipe_by_its_content(tmp_path):
    """A recipe's init checkpoint is named by the sha1 of its file, wherever it lies (relative
    paths are relative to the repository), as a trained model records it; a missing one fails
    before any work."""
    from yoho.errors import InputError
    from yoho.train.trainer import file_sha1

    (tmp_path / "a.pt").write_bytes(b"one")
    (tmp_path / "b.pt").write_bytes(b"one")
    (tmp_path / "c.pt").write_bytes(b"two")
    a, b, c = (folds.resolve_recipe({"init": str(tmp_path / n)}) for n in ("a.pt", "b.pt", "c.pt"))
    assert a == b and a["init"] == "sha1:" + file_sha1(tmp_path / "a.pt")
    assert folds.recipe_hash(a) != folds.recipe_hash(c) != folds.recipe_hash(folds.resolve_recipe({}))
    assert folds.resolve_recipe({"init": "/elsewhere/a.pt"}, init_sha1=file_sha1(tmp_path / "a.pt")) == a
    assert folds.init_file("benchmarks/x.pt") == folds.ROOT.parent / "benchmarks" / "x.pt"
    with pytest.raises(InputError, match="not found"):
        folds.resolve_recipe({"init": str(tmp_path / "missing.pt")})


def _fake_scenes(root: Path, tags: dict[str, str]) -> Path:
    for name, tag in tags.items():
        (root / "fragments" / name).mkdir(parents=True)
        (root / "fragments" / name / "scene.json").write_text(json.dumps({"settings_tag": tag}))
    return root


def test_generated_scenes_name_a_recipe_by_what_they_hold_not_where(tmp_path):
    from yoho.errors import InputError

    a = _fake_scenes(tmp_path / "a", {"procedural-room-000": "t0", "kitchen.rescan0": "t1"})
    b = _fake_scenes(tmp_path / "elsewhere" / "b", {"kitchen.rescan0": "t1", "procedural-room-000": "t0"})
    c = _fake_scenes(tmp_path / "c", {"procedural-room-000": "t0", "kitchen.rescan0": "other seed"})
    ra, rb, rc = (folds.resolve_recipe({"generated": str(p)}) for p in (a, b, c))
    assert ra["generated"].startswith(folds.GENERATED_PREFIX) and str(a) not in ra["generated"]
    assert folds.recipe_hash(ra) == folds.recipe_hash(rb) != folds.recipe_hash(rc)
    assert folds.recipe_hash(ra) != folds.recipe_hash(folds.resolve_recipe({}))
    # a trained model's recorded tag stands for the folder, which may be gone
    assert folds.resolve_recipe({"generated": "/gone"}, ra["generated"][len(folds.GENERATED_PREFIX):]) == ra
    with pytest.raises(InputError, match="not a yoho make-scenes folder"):
        folds.resolve_recipe({"generated": str(tmp_path / "empty")})
    # recipes.json names the scenes by tag; --generated says where they are, and is checked
    named = {"generated": ra["generated"]}
    assert folds.recipe_hash(folds.resolve_recipe(named)) == folds.recipe_hash(ra)
    assert folds.locate_generated(named, str(b)) == {"generated": str(b)}
    with pytest.raises(InputError, match="not the recipe's"):
        folds.locate_generated(named, str(c))
    with pytest.raises(InputError, match="--generated DIR"):
        folds.locate_generated(named, None)
    assert folds.locate_generated({"patches_per_pair": 128}, None) == {"patches_per_pair": 128}


def test_inert_options_are_off_by_default():
    from yoho.train.trainer import TrainConfig

    defaults = folds.resolve_recipe({})
    assert {k: defaults[k] for k in folds.INERT} == folds.INERT
    on = folds.resolve_recipe({"max_icp_shift": 0.1})
    assert folds.recipe_hash(on) != folds.recipe_hash(defaults)
    assert set(folds.INERT) <= {f.name for f in __import__("dataclasses").fields(TrainConfig)}


def test_every_committed_fold_model_sits_under_its_recipes_hash():
    recipes = {folds.recipe_hash(folds.resolve_recipe(r["set"])): name
               for name, r in folds.load_recipes().items()}
    models = sorted(folds.WEIGHTS_DIR.glob("*/*.npz"))
    assert models, "no committed fold models"
    for w in models:
        assert folds.recipe_hash(folds.stored_recipe(w)) == w.parent.name, w
        assert w.parent.name in recipes, f"{w}: its recipe is not in recipes.json"
        assert json.loads((w.parent / "recipe.json").read_text())["name"] == recipes[w.parent.name]


def test_the_shipped_recipe_made_the_shipped_weights_and_has_its_fold_models():
    """folds.SHIPPED (the yardstick's default baseline, the suite's default fold models) is the
    recipe the shipped weights were trained with, and its fold models are stored, one per
    held-out scene."""
    recipe = folds.resolve_recipe(folds.load_recipes()[folds.SHIPPED]["set"])
    assert folds.stored_recipe(ROOT / "src" / "yoho" / "weights" / "yoho_pn.npz") == recipe
    models = sorted((folds.WEIGHTS_DIR / folds.recipe_hash(recipe)).glob("*.npz"))
    assert models
    from evidence.harness import held_out_scene

    assert [f"{held_out_scene(str(w))}.npz" for w in models] == [w.name for w in models]


def test_the_shipped_second_network_is_the_two_scale_recipe_with_its_fold_models():
    """yoho.nn.SECOND_WEIGHTS (``--second-weights shipped``) was trained with the recipe whose
    fold models the yardstick carried as the second network (TRAINING.md), and has them stored."""
    from yoho.nn import SECOND_WEIGHTS

    recipe = folds.resolve_recipe(folds.load_recipes()["two-scale-triplet-lr5e-4"]["set"])
    assert folds.stored_recipe(SECOND_WEIGHTS) == recipe
    assert recipe["patch"]["context_radius"] == 0.6
    assert len(list((folds.WEIGHTS_DIR / folds.recipe_hash(recipe)).glob("*.npz"))) == len(
        list((folds.WEIGHTS_DIR / folds.recipe_hash(folds.resolve_recipe(
            folds.load_recipes()[folds.SHIPPED]["set"]))).glob("*.npz")))


# ----------------------------------------------------------------------------- figures

def _records(success: dict, seeds=(0, 1), scene="a", bench="3DMatch"):
    """Records of pairs (0, k + 2) whose RANSAC succeeds where ``success[k]`` holds (ICP
    always), IR 0.2 on success and 0.01 otherwise."""
    out = []
    for seed in seeds:
        for k, ok in success.items():
            out.append({"benchmark": bench, "scene": scene, "i": 0, "j": k + 2, "seed": seed,
                        "IR": 0.2 if ok else 0.01, "n_correspondences": 100, "success": True,
                        "unrefined": {"success": ok}})
    return out


def test_summary_counts_pairs_over_seeds():
    recs = _records({0: True, 1: False, 2: True, 3: False})
    s = folds.summarise(recs)
    assert s["n_pairs"] == 4 and s["n_rr_pairs"] == 4 and s["seeds"] == [0, 1]
    assert s["RR"] == 0.5 and s["RR_icp"] == 1.0 and s["FMR"] == 0.5
    assert s["RR_per_seed"] == [0.5, 0.5]
    assert s["correct_matches_median"] == pytest.approx(10.5)  # median of 20, 20, 1, 1
    assert s["IR"] == pytest.approx(0.105)


def test_paired_difference_and_verdict():
    base = folds.per_pair(_records({k: k < 10 for k in range(40)}) + _records({k: k < 5 for k in range(40)}, scene="b"))
    better = folds.per_pair(_records({k: k < 30 for k in range(40)}) + _records({k: k < 25 for k in range(40)}, scene="b"))
    d = folds.paired(base, better, ("3DMatch",), n_boot=500, seed=0)
    assert d["RR"]["diff"] == pytest.approx(0.5) and d["RR"]["n"] == 80
    assert d["RR"]["low"] > 0 and d["RR_icp"]["diff"] == 0.0
    assert folds.verdict(d) == "better"
    assert folds.verdict(folds.paired(better, base, ("3DMatch",), n_boot=500, seed=0)) == "worse"
    same = folds.paired(base, base, ("3DMatch",), n_boot=500, seed=0)
    assert folds.verdict(same) == "tie" and same["IR"]["diff"] == 0.0
    assert folds.paired(base, better, ("3DLoMatch",), n_boot=500, seed=0)["RR"]["n"] == 0


def test_seed_twins_differ_by_the_training_seed_alone():
    recipes = {"a": {"set": {}}, "b": {"set": {"seed": 1}}, "c": {"set": {"patches_per_pair": 128}},
               "d": {"set": {"patches_per_pair": 128, "seed": 2}}, "e": {"set": {"seed": 0}}}
    assert folds.seed_twins(recipes) == [("a", "b"), ("b", "e"), ("c", "d")]  # a and e are one recipe


def test_the_training_spread_widens_the_intervals_in_quadrature():
    diffs = {"both": {f: {"diff": 0.02, "low": 0.005, "high": 0.04, "n": 100} for f in folds.FIGURES},
             "3DMatch, mean of scenes": {f: {"diff": 0.02, "low": 0.005, "high": 0.04, "n": 50} for f in folds.FIGURES}}
    sd = {scope: {f: 0.01 for f in folds.FIGURES} for scope in folds.SPREAD_SCOPES}
    fold_pairs = {"x": {"3DMatch": 30, "3DLoMatch": 30}, "y": {"3DMatch": 10, "3DLoMatch": 10}}
    wide = folds.widen(diffs, {"sd": sd}, fold_pairs)
    scale = np.sqrt(0.75 ** 2 + 0.25 ** 2)  # the folds' shares of the pooled pairs
    extra = 1.96 * 0.01 * scale
    assert wide["both"]["RR"]["low"] == pytest.approx(0.02 - np.hypot(0.015, extra))
    assert wide["both"]["RR"]["high"] == pytest.approx(0.02 + np.hypot(0.02, extra))
    assert wide["both"]["RR"]["diff"] == 0.02  # the estimate itself does not move
    extra_mean = 1.96 * 0.01 * np.sqrt(0.5)  # the mean of scenes: equal shares
    assert wide["3DMatch, mean of scenes"]["IR"]["low"] == pytest.approx(0.02 - np.hypot(0.015, extra_mean))
    assert folds.verdict(diffs["both"]) == "better" and folds.verdict(wide["both"]) == "tie"


def test_stored_records_are_reused_only_for_their_own_weights(tmp_path):
    path = tmp_path / "scene.seed0.jsonl.gz"
    folds.write_records(path, {"weights_sha1": "abc"}, [{"x": 1}, {"x": 2}])
    assert folds.read_records(path, "abc") == [{"x": 1}, {"x": 2}]
    assert folds.read_records(path, "other") is None
    assert folds.read_records(tmp_path / "absent.jsonl.gz", "abc") is None
    with gzip.open(path, "rt") as fh:
        assert json.loads(fh.readline()) == {"weights_sha1": "abc"}
    # records without a "matching" are mutual ones; union ones live apart and are read as such
    assert folds.read_records(path, "abc", "union") is None
    union = folds.records_path(tmp_path / "h" / "s.npz", "scene", 0, tmp_path, "union")
    assert union == tmp_path / "h" / "scene.seed0.union.jsonl.gz"
    assert folds.records_path(tmp_path / "h" / "s.npz", "scene", 0, tmp_path) == tmp_path / "h" / "scene.seed0.jsonl.gz"
    folds.write_records(union, {"weights_sha1": "abc", "matching": "union"}, [{"x": 3}])
    assert folds.read_records(union, "abc", "union") == [{"x": 3}]
    assert folds.read_records(union, "abc") is None
    # records judged by another confidence model than the shipped one say which, and are read only for it
    judged = tmp_path / "judged.seed0.jsonl.gz"
    folds.write_records(judged, {"weights_sha1": "abc", "confidence_sha1": "c1"}, [{"x": 4}])
    assert folds.read_records(judged, "abc", confidence_sha1="c1") == [{"x": 4}]
    assert folds.read_records(judged, "abc") is None and folds.read_records(path, "abc", confidence_sha1="c1") is None
    # records of two networks' matches name the second one, and are kept and read apart
    two = folds.records_path(tmp_path / "h" / "s.npz", "scene", 0, tmp_path, second=tmp_path / "h2" / "s.npz")
    assert two == tmp_path / "h" / "scene.seed0.second-h2.jsonl.gz"
    folds.write_records(two, {"weights_sha1": "abc", "second_weights_sha1": "d2"}, [{"x": 5}])
    assert folds.read_records(two, "abc", second_sha1="d2") == [{"x": 5}]
    assert folds.read_records(two, "abc") is None and folds.read_records(path, "abc", second_sha1="d2") is None


# ----------------------------------------------------------------------------- the command

def _two_scene_benchmark(root: Path) -> None:
    """The tiny synthetic benchmark, its scene copied under a second name (two folds)."""
    make_tiny_benchmark(root)
    for sub in ("fragments", "benchmarks/3DMatch", "benchmarks/3DLoMatch"):
        shutil.copytree(root / sub / "synthetic-room", root / sub / "synthetic-room-copy")


def test_folds_trains_scores_and_then_reuses(tmp_path, capsys, monkeypatch):
    data = tmp_path / "data"
    _two_scene_benchmark(data)
    recipe = json.dumps({"quick": True, "batch_size": 16, "use_rgbd": False, "use_bunny": False})
    argv = ["--data", str(data), "--benchmark-data", str(data), "--set", recipe, "--baseline", "none",
            "--seeds", "0", "--weights-dir", str(tmp_path / "w"), "--records-dir", str(tmp_path / "r"),
            "--cache-dir", str(tmp_path / "cache"), "--bootstrap", "200", "--out", str(tmp_path / "out.json")]
    assert folds.main(argv) == 0
    report = json.loads((tmp_path / "out.json").read_text())
    assert sorted(report["folds"]) == ["synthetic-room", "synthetic-room-copy"]
    assert report["time"]["train_s"] > 0 and report["time"]["evaluate_s"] > 0
    pooled = report["pooled"]["3DMatch"]
    assert pooled["n_pairs"] == 12 and pooled["n_rr_pairs"] == 6  # 6 pairs a scene, 3 with j - i > 1
    assert 0.0 <= pooled["RR"] <= 1.0 and 0.0 <= pooled["FMR"] <= 1.0
    assert report["gap"]["synthetic-room"]["training_pairs"] is not None
    assert len(list((tmp_path / "w").glob("*/*.npz"))) == 2
    assert len(list((tmp_path / "r").glob("*/*.seed0.jsonl.gz"))) == 2
    card = json.loads((tmp_path / "w" / report["hash"] / "recipe.json").read_text())  # what the hash holds
    assert card["name"] == report["name"] and card["recipe"] == report["recipe"]
    capsys.readouterr()
    assert folds.main(argv) == 0  # everything stored: nothing trained or registered again
    again = json.loads((tmp_path / "out.json").read_text())
    assert again["time"] == {"train_s": 0.0, "evaluate_s": 0.0}
    assert again["pooled"] == report["pooled"]
    assert "verdict" not in capsys.readouterr().out
    # the screen: the fold with the most pairs (a tie here: the last by name), seed 0, stored
    assert folds.main([*argv, "--screen"]) == 0
    screen = json.loads((tmp_path / "out.json").read_text())
    assert list(screen["folds"]) == ["synthetic-room-copy"] and screen["seeds"] == [0]
    assert screen["folds"]["synthetic-room-copy"] == report["folds"]["synthetic-room-copy"]
    # one recipe, two matchings: the same fold models, no training, paired pair by pair
    monkeypatch.setattr(folds, "load_recipes", lambda path=None: {"tiny": {"set": json.loads(recipe)}})
    capsys.readouterr()
    union_argv = [*argv[:4], "--recipe", "tiny", "--baseline", "tiny", "--matching", "union", *argv[8:]]
    assert folds.main(union_argv) == 0
    union = json.loads((tmp_path / "out.json").read_text())
    assert union["matching"] == "union" and union["hash"] == report["hash"]
    assert union["time"]["train_s"] == 0.0 and union["time"]["evaluate_s"] > 0
    assert union["baseline_report"]["pooled"] == report["pooled"]  # the stored mutual records
    assert set(union["paired"]["diffs"]) >= {"3DMatch", "3DLoMatch", "both"}
    assert "training_spread" not in union["paired"]  # the same models: no spread between trainings
    assert "union matching" in capsys.readouterr().out
    assert len(list((tmp_path / "r").glob("*/*.seed0.union.jsonl.gz"))) == 2
    # both sides union: the same models and matching, nothing to pair; the baseline's union
    # records are read as stored
    assert folds.main([*union_argv, "--baseline-matching", "union"]) == 0
    same = json.loads((tmp_path / "out.json").read_text())
    assert same["paired"] is None and same["time"]["evaluate_s"] == 0.0
    # a second network's matches beside the first's: the same fold models twice add no match, so
    # the records differ from the network's own in nothing but where they are kept
    second_argv = [*argv[:4], "--recipe", "tiny", "--baseline", "tiny", "--second-recipe", "tiny", *argv[8:]]
    assert folds.main(second_argv) == 0
    two = json.loads((tmp_path / "out.json").read_text())
    assert two["second_recipe"] == json.loads(recipe) and two["time"]["train_s"] == 0.0
    assert two["time"]["evaluate_s"] > 0 and two["baseline_report"]["pooled"] == report["pooled"]
    assert all(d["diff"] == 0.0 for d in two["paired"]["diffs"]["both"].values())
    assert len(list((tmp_path / "r").glob(f"*/*.seed0.second-{report['hash']}.jsonl.gz"))) == 2
    # the baseline with the same second network: the same models on both sides, nothing to pair
    assert folds.main([*second_argv, "--baseline-second-recipe", "tiny"]) == 0
    same_two = json.loads((tmp_path / "out.json").read_text())
    assert same_two["paired"] is None and same_two["time"]["evaluate_s"] == 0.0
    with pytest.raises(SystemExit) as exc:
        folds.main([*second_argv, "--baseline-second-recipe", "no-such-recipe"])
    assert exc.value.code == 2 and "--baseline-second-recipe no-such-recipe" in capsys.readouterr().err


def test_folds_rejects_an_unknown_recipe_or_fold(tmp_path, capsys):
    data = tmp_path / "data"
    make_tiny_benchmark(data)
    with pytest.raises(SystemExit) as exc:
        folds.main(["--data", str(data), "--recipe", "no-such-recipe"])
    assert exc.value.code == 2 and "no-such-recipe" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        folds.main(["--data", str(data), "--benchmark-data", str(data), "--set", "{}", "--folds", "nowhere"])
    assert "nowhere" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        folds.main(["--data", str(data), "--set", '{"patches_per_pair": "many", "bogus": 1}'])
    assert "the recipe" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # nothing stored: --stored-only trains nothing and says so
        folds.main(["--data", str(data), "--benchmark-data", str(data), "--set", "{}", "--stored-only",
                    "--baseline", "none", "--weights-dir", str(tmp_path / "w"), "--records-dir", str(tmp_path / "r")])
    assert "no stored fold model" in capsys.readouterr().err
    assert not list((tmp_path / "w").glob("*/*"))  # neither a model nor a recipe card
    with pytest.raises(SystemExit):  # an arch the model cannot take, before any work
        folds.main(["--data", str(data), "--benchmark-data", str(data), "--set", '{"arch": 3}'])
    err = capsys.readouterr().err
    assert "the recipe" in err and "arch must be" in err
    with pytest.raises(SystemExit):  # how stored baseline records were judged means nothing without them
        folds.main(["--data", str(data), "--benchmark-data", str(data), "--set", "{}",
                    "--baseline-confidence-folds", str(tmp_path)])
    assert "--baseline-records-dir" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a folder without the fold's model, before any work
        folds.main(["--data", str(data), "--benchmark-data", str(data), "--set", "{}",
                    "--baseline-records-dir", str(tmp_path), "--baseline-confidence-folds", str(tmp_path)])
    assert "--baseline-confidence-folds: no" in capsys.readouterr().err


def test_a_fold_training_stopped_at_its_time_limit_continues_where_it_stopped(tmp_path, capsys):
    """--time-limit stops a fold's training after an epoch (its state beside the fold model, no
    report); the same command continues it, and the fold's log and time count both parts."""
    data = tmp_path / "data"
    _two_scene_benchmark(data)
    recipe = json.dumps({"quick": True, "batch_size": 16, "use_rgbd": False, "use_bunny": False})
    argv = ["--data", str(data), "--benchmark-data", str(data), "--set", recipe, "--baseline", "none",
            "--seeds", "0", "--weights-dir", str(tmp_path / "w"), "--records-dir", str(tmp_path / "r"),
            "--cache-dir", str(tmp_path / "cache"), "--bootstrap", "200", "--out", str(tmp_path / "out.json"),
            "--folds", "synthetic-room"]
    assert folds.main([*argv, "--time-limit", "1e-9"]) == 0
    assert "stopped at the time limit" in capsys.readouterr().out
    assert not (tmp_path / "out.json").exists() and not list((tmp_path / "w").glob("*/*.npz"))
    state, = (tmp_path / "w").glob("*/*.resume.pt")
    assert folds.main(argv) == 0
    report = json.loads((tmp_path / "out.json").read_text())
    assert list(report["folds"]) == ["synthetic-room"] and not state.exists()
    summary = json.loads(state.with_name("synthetic-room.train.json").read_text())
    history = summary["history"]
    assert [h["stage"] for h in history] == ["backbone", "embedder", "regressor"]
    assert summary["train_seconds"] >= history[-1]["elapsed_s"] >= history[0]["elapsed_s"]
    log = state.with_name("synthetic-room.train.log").read_text()
    assert "stopped after stage 1 epoch 1" in log and "resumed from" in log
    with pytest.raises(SystemExit):
        folds.main([*argv, "--time-limit", "0"])
    assert "--time-limit must be > 0" in capsys.readouterr().err


def test_train_only_trains_the_missing_fold_model_and_registers_nothing(tmp_path, capsys):
    """--train-only trains a fold model (its recipe card beside it) and stops: no records, no
    report; a second call finds it stored. With --stored-only it is refused."""
    data = tmp_path / "data"
    _two_scene_benchmark(data)
    recipe = json.dumps({"quick": True, "batch_size": 16, "use_rgbd": False, "use_bunny": False})
    argv = ["--data", str(data), "--benchmark-data", str(data), "--set", recipe, "--baseline", "none",
            "--weights-dir", str(tmp_path / "w"), "--records-dir", str(tmp_path / "r"),
            "--cache-dir", str(tmp_path / "cache"), "--out", str(tmp_path / "out.json"),
            "--folds", "synthetic-room", "--train-only"]
    assert folds.main(argv) == 0
    assert "trained in" in capsys.readouterr().out
    model, = (tmp_path / "w").glob("*/synthetic-room.npz")
    assert (model.parent / "recipe.json").is_file() and (model.parent / "synthetic-room.train.json").is_file()
    assert not (tmp_path / "out.json").exists() and not list((tmp_path / "r").rglob("*.jsonl.gz"))
    assert folds.main(argv) == 0
    assert "(stored)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        folds.main([*argv, "--stored-only"])
    assert "exclude each other" in capsys.readouterr().err
