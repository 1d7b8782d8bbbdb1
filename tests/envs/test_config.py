"""Config loading: strict schema, dotted errors, overrides, and fuzzing (Hypothesis)."""

import copy

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formation_env
from formation_env.config import ScenarioConfig, load_config, scenario_path
from formation_env.errors import ConfigError
from formation_env.scenario import Scenario

SCENARIOS = formation_env.list_scenarios()


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_loads_and_builds(name):
    cfg = load_config(name)
    assert isinstance(cfg, ScenarioConfig) and cfg.name == name
    sc = Scenario.from_config(cfg)
    assert sc.slots.shape == (cfg.robots.count, 2)


def test_load_from_path_dict_and_config(tmp_path):
    raw = yaml.safe_load(scenario_path("corridor").read_text())
    p = tmp_path / "mine.yaml"
    p.write_text(yaml.safe_dump(raw))
    a = load_config(p)
    b = load_config(raw)
    c = load_config(a)
    assert a == b == c


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"law.v_max": "1e5"}, r"law\.v_max: Input should be a valid number \(got '1e5'\)"),
        ({"law.dt": 0.0}, r"law\.dt: Input should be greater than or equal to 0\.000001"),
        ({"robots.count": 0}, r"robots\.count: Input should be greater than or equal to 1"),
        ({"robots.colour": "red"}, r"robots\.colour: Extra inputs are not permitted"),
        (
            {"control.mode": "torque"},
            r"control\.mode: Input should be 'lambda', 'shaping' or 'velocity'",
        ),
        ({"robots.mass": [1.0, 2.0]}, r"robots\.mass: expected one value per robot \(4\), got 2"),
        (
            {"obstacles.2.radius": -0.1},
            r"obstacles\.2\.circle\.radius: Input should be greater than or equal to 0\.000001",
        ),
        ({"obstacles.7": 1}, r"overrides\.obstacles\.7: obstacles\.7 is not an index"),
        ({"law.v_max.x": 1}, r"overrides\.law\.v_max\.x: law\.v_max holds a value"),
        (
            {"constraints": [{"type": "distance", "robots": [0, 9]}]},
            r"constraints\.0 \(distance\): robot index 9 out of range",
        ),
        (
            {"formation.shape": "offsets"},
            r"formation\.offsets: shape 'offsets' needs exactly 4 offsets",
        ),
        ({"goal.robots": [5]}, r"goal\.robots: robot index 5 out of range for 4 robots"),
        ({"law.tau": float("nan")}, r"law\.tau: Input should be a finite number"),
    ],
)
def test_errors_name_the_path_value_and_expectation(overrides, match):
    with pytest.raises(ConfigError, match=match):
        load_config("corridor", overrides)


def test_overrides_apply():
    cfg = load_config(
        "corridor", {"law.v_max": 4.0, "control.mode": "shaping", "obstacles.2.radius": 0.2}
    )
    assert cfg.law.v_max == 4.0 and cfg.control.mode == "shaping" and cfg.obstacles[2].radius == 0.2
    assert load_config("corridor").law.v_max == 1.0  # the shipped file is untouched


def test_semantic_errors_at_build_time():
    inconsistent = {
        "constraints": [
            {"type": "distance", "robots": [0, 1], "length": 0.5},
            {"type": "distance", "robots": [1, 2], "length": 0.5},
            {"type": "distance", "robots": [0, 2], "length": 5.0},
        ]
    }
    with pytest.raises(ConfigError, match="holonomic constraints cannot all hold"):
        formation_env.parallel_env("corridor", overrides=inconsistent)
    with pytest.raises(ConfigError, match=r"robot 0 .* overlaps"):
        formation_env.parallel_env("corridor", overrides={"obstacles.2.center": [0.25, 0.0]})
    with pytest.raises(ConfigError, match=r"obstacles\.0 \(polygon\)"):
        formation_env.parallel_env(
            "corridor",
            overrides={
                "obstacles.0": {"type": "polygon", "vertices": [[0, 0], [1, 1], [1, 0], [0, 1]]}
            },
        )


# ----------------------------------------------------------------------------- fuzzing

_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 50),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.lists(st.floats(-10, 10), max_size=5),
    st.just([]),
    st.just({}),
    st.lists(st.lists(st.integers(-2, 6), min_size=2, max_size=2), max_size=3),
)


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


def _set(node, path, value):
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


RAW = {name: yaml.safe_load(scenario_path(name).read_text()) for name in SCENARIOS}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzzed_configs_load_or_raise_config_error(data):
    name = data.draw(st.sampled_from(SCENARIOS))
    raw = copy.deepcopy(RAW[name])
    paths = list(_paths(raw))
    for _ in range(data.draw(st.integers(1, 3))):
        kind = data.draw(st.sampled_from(["replace", "delete", "add"]))
        path = data.draw(st.sampled_from(paths))
        try:
            if kind == "replace":
                _set(raw, path, data.draw(_VALUES))
            elif kind == "delete":
                parent = raw
                for k in path[:-1]:
                    parent = parent[k]
                del parent[path[-1]]
            else:
                parent = raw
                for k in path[:-1]:
                    parent = parent[k]
                if isinstance(parent, dict):
                    parent[
                        data.draw(st.sampled_from(["extra", "radius", "type", "robots", "count"]))
                    ] = data.draw(_VALUES)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed or replaced the path's parent
    try:
        cfg = load_config(raw)
    except ConfigError:
        return
    # what loads must also build (or be refused with a ConfigError, never another exception)
    try:
        env = formation_env.parallel_env(cfg, max_cycles=3)
        env.reset(seed=0)
        env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents})
    except ConfigError:
        return


def _numeric_leaves(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _numeric_leaves(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _numeric_leaves(v, (*prefix, i))
    elif isinstance(node, int | float) and not isinstance(node, bool):
        yield prefix


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("name", SCENARIOS)
def test_huge_numbers_are_refused_by_name_and_in_range_ones_never_overflow(name):
    """Every number of every scenario, set to ±1.8e308 or 1e200, raises a ConfigError naming its
    dotted path (they used to overflow into inf/NaN deep in numpy); values just inside the
    ±LIMIT range load or raise ConfigError, without a floating-point warning."""
    from formation_env.config import LIMIT
    from formation_env.envs.core import FormationCore

    leaves = list(_numeric_leaves(RAW[name]))
    assert leaves
    for path in leaves:
        dotted = ".".join(str(k) for k in path)
        for value in (1.7976931348623157e308, -1.7976931348623157e308, 1e200):
            raw = copy.deepcopy(RAW[name])
            _set(raw, path, value)
            with pytest.raises(ConfigError) as err:
                FormationCore(load_config(raw), 1)
            msg = str(err.value)  # names the path (pydantic adds union tags between its keys)
            assert msg.startswith(str(path[0])) and f".{path[-1]}" in msg, (dotted, msg)
        for value in (0.99 * LIMIT, -0.99 * LIMIT):
            raw = copy.deepcopy(RAW[name])
            _set(raw, path, value)
            try:
                FormationCore(load_config(raw), 1)
            except ConfigError:
                pass
