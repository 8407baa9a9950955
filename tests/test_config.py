"""Configuration: one to_dict / from_dict / validate for every ``*Config``; DSG copies its config;
``DSGConfig.seed`` reaches the perception noise."""

import dataclasses
import importlib
import json
import pkgutil
from dataclasses import replace

import numpy as np
import pytest

import dsg_env
from dsg_env.bench.runner import BenchConfig
from dsg_env.change.config import ChangeConfig, CurrentViewConfig, OptimalViewConfig
from dsg_env.config import from_dict, override, to_dict, validate
from dsg_env.eval.config import EvalConfig
from dsg_env.mapping.config import AssociationConfig, MapConfig
from dsg_env.perception import OracleConfig, OracleNoiseConfig, make_detector
from dsg_env.pipeline import DSG, DSGConfig, config_detector


def _config_classes() -> list[type]:
    out = {}
    for m in pkgutil.walk_packages(dsg_env.__path__, "dsg_env."):
        if m.name.startswith("dsg_env.cli") or m.name.endswith("_gsplat"):
            continue
        mod = importlib.import_module(m.name)
        for v in vars(mod).values():
            if (isinstance(v, type) and dataclasses.is_dataclass(v) and v.__name__.endswith("Config")
                    and v.__module__ == mod.__name__):
                out[f"{v.__module__}.{v.__qualname__}"] = v
    return [out[k] for k in sorted(out)]


CONFIGS = _config_classes()


def test_every_config_class_is_found():
    names = {c.__name__ for c in CONFIGS}
    assert len(CONFIGS) >= 30 and {"DSGConfig", "MapConfig", "OracleConfig", "DynThorConfig", "BenchConfig"} <= names


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_config_round_trip_through_json(cls):
    c = cls()
    d = json.loads(json.dumps(to_dict(c)))  # JSON-native: what results.json and manifests hold
    assert from_dict(cls, d) == c
    assert to_dict(from_dict(cls, d)) == d


def test_round_trip_keeps_non_default_nested_values():
    c = DSGConfig(method="conceptgraphs", perception="oracle-noisy", seed=7)
    c.map.optim.iterations = 3
    c.change.current.tau_low = 0.2
    d = json.loads(json.dumps(c.to_dict()))
    back = DSGConfig.from_dict(d)
    assert back == c and back.map.optim.iterations == 3 and back.change.current.tau_low == 0.2
    assert DSGConfig.from_dict({"map": {"optim": {"iterations": 4}}}).map.optim.iterations == 4  # partial: defaults


def test_from_dict_names_unknown_keys_and_bad_types():
    with pytest.raises(ValueError, match=r"DSGConfig\.map\.optim: unknown OptimConfig keys \['iters'\]"):
        DSGConfig.from_dict({"map": {"optim": {"iters": 3}}})
    with pytest.raises(ValueError, match=r"DSGConfig\.map\.width: expected int"):
        DSGConfig.from_dict({"map": {"width": "wide"}})


def test_out_of_range_thresholds_raise_naming_the_field():
    bad_tau = DSGConfig(change=ChangeConfig(current=CurrentViewConfig(tau_low=0.95, tau_high=0.9)))
    with pytest.raises(ValueError, match=r"DSGConfig\.change\.current: tau_low \(0\.95\) must be < tau_high"):
        validate(bad_tau)
    with pytest.raises(ValueError, match=r"change\.current: tau_high must be in \[0\.0, 1\.0\]"):
        validate(DSGConfig(change=ChangeConfig(current=CurrentViewConfig(tau_high=1.5))))
    with pytest.raises(ValueError, match=r"DSGConfig\.map\.association: min_geometry must be in \[0\.0, 1\.0\]"):
        validate(DSGConfig(map=MapConfig(association=AssociationConfig(min_geometry=-0.1))))
    with pytest.raises(ValueError, match="iou_threshold must be in"):
        EvalConfig(iou_threshold=-0.3)
    with pytest.raises(ValueError, match=r"change\.optimal: min_height .* must be < max_height"):
        validate(DSGConfig(change=ChangeConfig(optimal=OptimalViewConfig(min_height=2.5))))
    with pytest.raises(ValueError, match="tau_low"):  # DSG validates the tree it is given
        DSG(bad_tau, detector=object())
    with pytest.raises(ValueError, match="tau_low"):
        DSGConfig.from_dict({"change": {"current": {"tau_low": 0.95}}})
    assert validate(DSGConfig()) == DSGConfig()  # the defaults are valid


def test_building_a_second_dsg_never_changes_the_first():
    cfg = DSGConfig()
    a = DSG(replace(cfg, method="conceptgraphs"), detector=object())
    assert a.config.map.association.mode == "points"
    b = DSG(cfg, detector=object())
    assert a.config.map.association.mode == "points" and b.config.map.association.mode == "mask"
    assert cfg == DSGConfig()  # the caller's config is never written
    cfg.map.optim.iterations = 1
    assert a.config.map.optim.iterations == b.config.map.optim.iterations == 10


@pytest.fixture(scope="module")
def frames():
    from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

    sim = BuiltinSimulator(BuiltinConfig(width=96, height=72, shadows=False))
    out = [sim.reset("FloorPlan1", seed=0)]
    for a in ("RotateRight", "RotateRight", "MoveAhead"):
        out.append(sim.step(action=a).frame)
    return out


def _detection_bytes(detector, frames) -> bytes:
    parts = []
    for f in frames:
        for d in detector.detect(f):
            parts += [d.label.encode(), np.packbits(d.mask).tobytes(), np.float32(d.score).tobytes(),
                      np.asarray(d.feature, np.float32).tobytes()]
    return b"".join(parts)


def test_dsg_seed_reaches_the_perception_noise(frames):
    def run(seed):
        return _detection_bytes(DSG(DSGConfig(perception="oracle-noisy", seed=seed)).detector, frames)

    assert run(1) == run(1)  # equal seeds: equal bytes
    assert run(1) != run(2) and run(0) != run(1)  # different seeds: different noisy runs
    # the noise seed is the perception child of the root seed's split, as if set explicitly
    s = DSGConfig(seed=1).seeds()["perception"]
    alone = make_detector("oracle-noisy", OracleConfig(noise=OracleNoiseConfig(seed=s)))
    assert run(1) == _detection_bytes(alone, frames)
    # the benchmark's seed is the root its methods (and the oracle-map ceiling) get
    assert config_detector(BenchConfig(perception="oracle-noisy", seed=3).dsg_config("dsg")).config.noise.seed == \
        DSGConfig(seed=3).seeds()["perception"]


def test_the_root_seed_is_split_with_seed_sequence_spawn():
    s = DSGConfig(seed=5).seeds()
    kids = np.random.SeedSequence(5).spawn(3)
    assert list(s) == ["perception", "map", "relations"] and len(set(s.values())) == 3
    assert s == {k: int(c.generate_state(1)[0]) for k, c in zip(s, kids)}
    assert DSGConfig(seed=5).seeds() == s and DSGConfig(seed=6).seeds() != s


def test_dotted_overrides_copy_convert_and_name_the_field():
    cfg = DSGConfig()
    new = override(cfg, ["map.optim.iterations=20", "map.device=cuda", "change.current.tau_low=0.25",
                         "visual_context=false", "relations.candidates={}"])
    assert (new.map.optim.iterations, new.map.device, new.change.current.tau_low, new.visual_context) == \
        (20, "cuda", 0.25, False)
    assert cfg == DSGConfig()  # a copy
    assert override(cfg, []) == cfg
    with pytest.raises(ValueError, match=r"DSGConfig\.map\.optim: no field 'iterationz'; OptimConfig has iterations"):
        override(cfg, ["map.optim.iterationz=3"])
    with pytest.raises(ValueError, match=r"DSGConfig\.map\.optim\.iterations: expected int, got 'many'"):
        override(cfg, ["map.optim.iterations=many"])
    with pytest.raises(ValueError, match=r"DSGConfig\.map\.width is a int, not a configuration"):
        override(cfg, ["map.width.x=3"])
    with pytest.raises(ValueError, match="expected PATH=VALUE"):
        override(cfg, ["map.optim.iterations"])
    with pytest.raises(ValueError, match=r"change\.current: tau_low \(0\.95\) must be < tau_high"):
        override(cfg, ["change.current.tau_low=0.95"])


def test_bench_overrides_reach_every_method_and_its_cache_key():
    b = BenchConfig(overrides=["map.optim.iterations=3"])
    assert b.dsg_config("dynamicgsg").map.optim.iterations == 3
    assert b.dsg_config("dsg") == BenchConfig(map_iterations=3).dsg_config("dsg")
    assert b.task_hash("dsg") != BenchConfig().task_hash("dsg")  # the resolved config is in the cache key
    with pytest.raises(ValueError, match="--methods"):
        BenchConfig(overrides=["method=dsg"]).validate()
    with pytest.raises(ValueError, match="iterationz"):
        BenchConfig(overrides=["map.optim.iterationz=3"]).validate()


# -- the one tree: perception, reasoner and describer are fields (tagged unions) -------------------
from dsg_env.perception import FoundationConfig, PerceptionConfig  # noqa: E402
from dsg_env.relations.config import (  # noqa: E402
    DescriberConfig,
    LLMRelationsConfig,
    ReasonerConfig,
    VLMDescriberConfig,
    make_describer,
    make_reasoner,
)
from dsg_env.relations.reason import GeometricConfig, GeometricReasoner, LLMReasoner  # noqa: E402


def test_perception_is_a_tagged_union_set_by_name_dict_or_dotted_path():
    noisy = DSGConfig(perception="oracle-noisy").perception
    assert noisy.kind == "oracle-noisy" and isinstance(noisy.config, OracleConfig) and noisy.config.noise.enabled
    assert DSGConfig.from_dict({"perception": "oracle-noisy"}).perception == noisy
    f = DSGConfig.from_dict({"perception": {"kind": "foundation", "config": {"box_threshold": 0.3}}}).perception
    assert f == PerceptionConfig("foundation", FoundationConfig(box_threshold=0.3))
    cfg = override(DSGConfig(), ["perception.kind=foundation"])  # a new kind gets its own defaults
    assert cfg.perception == PerceptionConfig("foundation")
    assert override(DSGConfig(), ["perception=oracle-noisy"]).perception == noisy
    assert override(DSGConfig(perception="oracle-noisy"), ["perception.config.noise.miss_prob=0.5"]) \
        .perception.config.noise.miss_prob == 0.5
    with pytest.raises(ValueError, match=r"DSGConfig\.perception: config: kind 'foundation' needs a FoundationConfig"):
        validate(DSGConfig(perception=PerceptionConfig("foundation", OracleConfig())))
    with pytest.raises(ValueError, match=r"DSGConfig\.perception\.kind: unknown kind 'yolo'"):
        DSGConfig.from_dict({"perception": {"kind": "yolo", "config": {}}})
    with pytest.raises(ValueError, match=r"DSGConfig\.perception: kind: unknown kind 'yolo'"):
        validate(DSGConfig(perception="yolo"))
    with pytest.raises(ValueError, match=r"DSGConfig\.perception\.config: unknown FoundationConfig keys \['noise'\]"):
        DSGConfig.from_dict({"perception": {"kind": "foundation", "config": {"noise": {}}}})


def test_reasoner_and_describer_are_fields_and_build_what_they_name():
    d = DSGConfig()
    assert isinstance(make_reasoner(d.reasoner), GeometricReasoner) and d.describer.kind == "rule"
    r = ReasonerConfig("geometric", GeometricConfig(min_contained=0.7))
    assert make_reasoner(r).config.min_contained == 0.7
    cfg = DSGConfig.from_dict({"reasoner": {"kind": "llm", "config": {"client": {
        "base_url": "http://127.0.0.1:9/v1", "model": "m", "api_key": "sk-secret", "cache_dir": ""}}},
        "describer": "vlm"})
    assert isinstance(cfg.reasoner.config, LLMRelationsConfig) and isinstance(cfg.describer.config, VLMDescriberConfig)
    assert isinstance(make_reasoner(cfg.reasoner), LLMReasoner)  # built, never called
    assert make_describer(DescriberConfig()).name == "rule"
    rec = cfg.record()  # what a run writes: no key
    assert rec["reasoner"]["config"]["client"]["api_key"] == "<set>" and "sk-secret" not in json.dumps(rec)
    assert DSGConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match=r"DSGConfig\.reasoner\.config: fallback must be"):
        override(cfg, ["reasoner.config.fallback=maybe"])


@pytest.mark.parametrize("cfg", [
    DSGConfig(perception=PerceptionConfig("foundation", FoundationConfig(box_threshold=0.3, classes=("Mug",)))),
    DSGConfig(perception="oracle-noisy", reasoner=ReasonerConfig("llm"), describer=DescriberConfig("vlm"), seed=5),
    DSGConfig(method="dynamicgsg", describer=DescriberConfig("rule"), visual_context=False),
], ids=["foundation", "llm-vlm", "rule"])
def test_round_trip_keeps_every_variant(cfg):
    assert DSGConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_the_root_seed_fills_every_consumer_and_a_dsg_records_the_tree():
    a = DSG(DSGConfig(perception="oracle-noisy", seed=4), detector=None)
    s = DSGConfig(seed=4).seeds()
    assert (a.config.perception.config.noise.seed, a.config.map.seed, a.config.relations.candidates.seed) == \
        (s["perception"], s["map"], s["relations"])
    assert a.detector.config.noise.seed == s["perception"] and a.map.config.seed == s["map"]
    explicit = DSGConfig(seed=4)
    explicit.map.seed = 11  # an explicit consumer seed is kept
    assert DSG(explicit, detector=object()).config.map.seed == 11
    info = a.run_info()
    assert info["config"] == a.config.record() and DSGConfig.from_dict(info["config"]) == a.config
    assert DSGConfig().resolved() == DSGConfig().resolved() and DSGConfig().map.seed is None  # resolving copies


def test_building_a_dsg_shares_no_part_of_the_callers_tree():
    cfg = DSGConfig(perception="oracle-noisy")
    a = DSG(cfg)
    assert a.config.perception is not cfg.perception and a.config.reasoner is not cfg.reasoner
    cfg.perception.config.noise.miss_prob = 0.9
    assert a.config.perception.config.noise.miss_prob == 0.1 and a.detector.config.noise.miss_prob == 0.1
    assert cfg.perception.config.noise.seed is None  # the caller's seeds stay unset


def test_the_env_dsg_source_takes_a_dsg_config():
    from dsg_env.envs.dynamic_scene import _config_from
    from dsg_env.envs.graph_sources import DSGSourceConfig, make_graph_source

    c = DSGSourceConfig.coerce({"map_width": 64, "map_height": 48, "perception": "oracle-noisy", "seed": 3})
    assert (c.dsg.map.width, c.dsg.map.height, c.dsg.perception.kind, c.dsg.seed) == (64, 48, "oracle-noisy", 3)
    assert DSGSourceConfig().dsg_config().map.width == 80  # the env's default resolution
    part = DSGSourceConfig.coerce({"dsg": {"map": {"optim": {"iterations": 2}}}, "relations": False})
    assert (part.dsg.map.width, part.dsg.map.optim.iterations, part.relations) == (80, 2, False)
    assert DSGSourceConfig.coerce(DSGConfig(seed=2)).dsg.seed == 2
    with pytest.raises(ValueError, match="unknown key"):
        DSGSourceConfig.coerce({"map_depth": 3})
    assert _config_from(None, {"dsg": {"map_width": 40}}).dsg.dsg.map.width == 40
    rec = make_graph_source("dsg-single", {"map_width": 40, "seed": 2}).record()
    assert rec["method"] == "dsg-single" and rec["map"]["width"] == 40 and rec["seed"] == 2
    assert rec["map"]["seed"] == DSGConfig(seed=2).seeds()["map"]  # the full, resolved tree
    assert from_dict(DSGSourceConfig, json.loads(json.dumps(to_dict(c)))) == c
